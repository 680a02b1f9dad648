# Failure case: a cold, humid room (8 °C, 95 % RH): the mist barely evaporates and lingers long after the scan.
name: fail_cold_humid
description: a cold and humid room; the cross lingers far past 6 s, so a sprayed plate stays fogged for the wiping
extends: paper_glass.yaml
room:
  temperature_c: 8.0
  humidity_pct: 95.0
