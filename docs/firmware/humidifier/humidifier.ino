// wiper-humidifier protocol v1 (docs/humidifier_protocol.md) for an Arduino (Uno/Nano/Leonardo/ESP32...).
// The mist disc driver's enable input is switched through a logic-level N-MOSFET on EN_PIN; PWM on that pin sets
// the intensity where the pin supports analogWrite (set HAS_PWM to 0 otherwise: only ON 100 is accepted).
// Watchdog: with the disc on, no valid command within wdtMs -> disc off, "EVT WATCHDOG OFF".

#include <Arduino.h>

#define EN_PIN 9          // to the MOSFET gate (100 ohm series, 100k pull-down keeps it off during reset)
#define HAS_PWM 1
#define MAX_LINE 64

static const char NAME[] = "wiper-humidifier";
static const int VERSION = 1;

static char line[MAX_LINE + 1];
static uint8_t len = 0;
static bool overflow = false;
static bool discOn = false;
static uint8_t intensity = 0;
static unsigned long wdtMs = 1000;
static unsigned long trips = 0;
static unsigned long lastCommand = 0;

static void applyOutput() {
  if (!discOn || intensity == 0) {
    digitalWrite(EN_PIN, LOW);
  } else if (HAS_PWM && intensity < 100) {
    analogWrite(EN_PIN, (int)((intensity * 255L) / 100));
  } else {
    digitalWrite(EN_PIN, HIGH);
  }
}

static void setDisc(bool on, uint8_t pct) {
  discOn = on && pct > 0;
  intensity = discOn ? pct : 0;
  applyOutput();
}

static void err(int code, const char *text) {
  Serial.print("ERR "); Serial.print(code); Serial.print(' '); Serial.println(text);
}

// Parses an unsigned decimal without leading zeros into *out; returns false if not one.
static bool parseUint(const char *s, long lo, long hi, long *out) {
  if (*s == '\0' || strlen(s) > 6 || (s[0] == '0' && s[1] != '\0')) return false;
  long v = 0;
  for (const char *p = s; *p; ++p) {
    if (*p < '0' || *p > '9') return false;
    v = v * 10 + (*p - '0');
  }
  if (v < lo || v > hi) return false;
  *out = v;
  return true;
}

static void handleLine(char *s) {
  size_t n = strlen(s);
  if (n > 0 && s[n - 1] == '\r') s[--n] = '\0';
  for (size_t i = 0; i < n; ++i) {
    if (s[i] < 0x20 || s[i] > 0x7e) { err(4, "bad character"); return; }
  }
  char *arg = strchr(s, ' ');
  if (arg) *arg++ = '\0';
  if (arg && strchr(arg, ' ')) { err(2, "too many arguments"); return; }
  long v = 0;
  if (!strcmp(s, "PING") || !strcmp(s, "OFF") || !strcmp(s, "STATUS") || !strcmp(s, "KA")) {
    if (arg) { err(2, "no argument expected"); return; }
  } else if (!strcmp(s, "ON")) {
    v = 100;
    if (arg && !parseUint(arg, 0, 100, &v)) { err(2, "intensity outside 0..100"); return; }
    if (!HAS_PWM && v != 0 && v != 100) { err(5, "no intensity control"); return; }
  } else if (!strcmp(s, "WDT")) {
    if (!arg || !parseUint(arg, 100, 10000, &v)) { err(2, "watchdog ms outside 100..10000"); return; }
  } else {
    err(1, "unknown command");
    return;
  }
  lastCommand = millis();  // every valid command feeds the watchdog
  if (!strcmp(s, "PING")) {
    Serial.print("HELLO "); Serial.print(NAME); Serial.print(' '); Serial.println(VERSION);
  } else if (!strcmp(s, "ON")) {
    setDisc(true, (uint8_t)v);
    Serial.print("OK ON "); Serial.println(intensity);
  } else if (!strcmp(s, "OFF")) {
    setDisc(false, 0);
    Serial.println("OK OFF");
  } else if (!strcmp(s, "KA")) {
    Serial.println("OK KA");
  } else if (!strcmp(s, "WDT")) {
    wdtMs = (unsigned long)v;
    Serial.print("OK WDT "); Serial.println(wdtMs);
  } else {  // STATUS
    Serial.print("OK STATUS "); Serial.print(discOn ? "ON " : "OFF ");
    Serial.print(intensity); Serial.print(' '); Serial.print(wdtMs); Serial.print(' '); Serial.println(trips);
  }
}

void setup() {
  pinMode(EN_PIN, OUTPUT);
  setDisc(false, 0);
  Serial.begin(115200);
  lastCommand = millis();
  Serial.print("HELLO "); Serial.print(NAME); Serial.print(' '); Serial.println(VERSION);
}

void loop() {
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\n') {
      line[len] = '\0';
      if (overflow) err(3, "line too long"); else handleLine(line);
      len = 0;
      overflow = false;
    } else if (len < MAX_LINE) {
      line[len++] = c;
    } else {
      overflow = true;
    }
  }
  if (discOn && (unsigned long)(millis() - lastCommand) > wdtMs) {  // wrap-safe
    setDisc(false, 0);
    trips++;
    Serial.println("EVT WATCHDOG OFF");
  }
}
