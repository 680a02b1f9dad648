"""Ground truth in twin logs: what a replay needs to score a recorded twin trial as the live run scored it.

On the twin, `run_on_devices` reads the simulator's ground truth (sim.backend.GroundTruth) for scoring only:
the plate's true angles and normal, the true mist mask of each frame, the true wiped fraction α_true and the
true contact wrench at every wiping tick. When a twin run is recorded:

- `RecordingTruth(truth)` stands in for the GroundTruth during the trial and remembers what each call that
  changes over time returned (contact_wrench, ink_alpha_pct), in call order;
- `write_truth(log, recording, masks)` logs, after the trial and before the log closes, on its own topics:
    /truth/angles         azimuth_deg, elevation_deg (deg)
    /truth/normal         normal_stage (unit vector, stage frame)
    /truth/mist_mask      one message per frame index: the bool mask as a PNG (0/255), base64
    /truth/ink_alpha      the values ink_alpha_pct() returned, in call order (%), and the final one
    /truth/contact_force  the wrenches contact_wrench() returned (N, N·m), in call order, with their tcp
    /truth/reality        the reality profile's drawn errors (reality(), sim/reality.py), as result.json lists them
- `RecordedTruth.from_reader(reader)` gives back the same methods over a log, serving the per-call values in
  the recorded order; `None` for a log without /truth/* topics (a hardware log: score without truth). A log
  written before the reality profile existed has no /truth/reality: its reality() is None, as its record had none.
"""

from __future__ import annotations

import base64

import numpy as np

from wiper_sim.record.codec import decode_image, encode_image
from wiper_sim.record.errors import LogError
from wiper_sim.record.reader import RunLogReader
from wiper_sim.record.writer import RunLog

TRUTH_TOPICS = ("/truth/angles", "/truth/normal", "/truth/mist_mask", "/truth/ink_alpha", "/truth/contact_force",
                "/truth/reality")


class RecordingTruth:
    """Passes every GroundTruth call through and remembers the answers that change during a trial."""

    def __init__(self, truth):
        self._truth = truth
        self.contact_calls: list[tuple[str, np.ndarray]] = []
        self.alpha_calls: list[float | None] = []
        self.reality_answer: dict | None = None
        # The normal as scoring first saw it: the stage's joints give a little under the wiping load, so asking
        # again at the end of the trial can answer differently in the last digits.
        self.normal_answer: np.ndarray | None = None

    def normal_stage(self) -> np.ndarray:
        value = self._truth.normal_stage()
        if self.normal_answer is None:
            self.normal_answer = np.array(value, float).reshape(3)
        return value

    def angles_deg(self) -> tuple[float, float]:
        return self._truth.angles_deg()

    def mist_mask(self, frame) -> np.ndarray | None:
        return self._truth.mist_mask(frame)

    def mist_visible_area_mm2(self) -> float:
        return self._truth.mist_visible_area_mm2()

    def ink_alpha_pct(self) -> float | None:
        value = self._truth.ink_alpha_pct()
        self.alpha_calls.append(value)
        return value

    def contact_wrench(self, tcp: str = "wiper") -> np.ndarray:
        wrench = np.asarray(self._truth.contact_wrench(tcp), float).reshape(6)
        self.contact_calls.append((tcp, wrench.copy()))
        return wrench

    def reality(self) -> dict | None:
        method = getattr(self._truth, "reality", None)
        self.reality_answer = None if method is None else method()
        return self.reality_answer


def write_truth(log: RunLog, recording: RecordingTruth, masks: dict[int, np.ndarray]) -> None:
    """Log the scoring truth of a finished twin trial on the /truth/* topics (see the module docstring).

    `masks` maps a frame's meta["index"] to its true mist mask (SimCamera.truth_masks)."""
    azimuth, elevation = recording.angles_deg()
    log.write("/truth/angles", {"azimuth_deg": float(azimuth), "elevation_deg": float(elevation)})
    normal = recording.normal_answer if recording.normal_answer is not None else recording.normal_stage()
    log.write("/truth/normal", {"normal_stage": np.asarray(normal, float).reshape(3)})
    for index in sorted(masks):
        mask = np.asarray(masks[index], bool)
        data = encode_image(mask.astype(np.uint8) * 255, "png", png_level=6)
        log.write("/truth/mist_mask", {"frame_index": int(index), "shape": list(mask.shape), "format": "png",
                                       "data": base64.b64encode(data).decode("ascii")})
    final = recording._truth.ink_alpha_pct()
    log.write("/truth/ink_alpha", {"calls": list(recording.alpha_calls), "final": final})
    log.write("/truth/contact_force", {"tcp": [tcp for tcp, _ in recording.contact_calls],
                                       "wrench": [w for _, w in recording.contact_calls]})
    if recording.reality_answer is not None:
        log.write("/truth/reality", {"reality": recording.reality_answer})
    log.flush()


class RecordedTruthError(LogError):
    """The replayed trial asked the recorded truth for more (or other) than the recorded run did."""


class RecordedTruth:
    """GroundTruth's scoring methods over a twin log's /truth/* topics.

    normal_stage(), angles_deg() and mist_mask(frame) are fixed answers; ink_alpha_pct() and
    contact_wrench(tcp) return the recorded answers in call order and raise RecordedTruthError (naming the file,
    the topic and the call) when the trial asks more often, or for another tcp, than the recorded run did.
    """

    def __init__(self, path: str, angles_deg: tuple[float, float], normal_stage: np.ndarray,
                 masks: dict[int, np.ndarray], alpha_calls: list, alpha_final: float | None,
                 contact_calls: list[tuple[str, np.ndarray]], reality: dict | None = None):
        self.path = path
        self._reality = reality
        self._angles = angles_deg
        self._normal = normal_stage
        self._masks = masks
        self._alpha_calls, self._alpha_final = alpha_calls, alpha_final
        self._contact_calls = contact_calls
        self._alpha_index = 0
        self._contact_index = 0

    @classmethod
    def from_reader(cls, reader: RunLogReader) -> RecordedTruth | None:
        """The recorded truth, or None where the log has no /truth/* topic at all (a hardware log). A log with
        some truth topics but not all raises LogError naming the missing topic."""
        present = reader.topics
        if not any(t in present for t in TRUTH_TOPICS):
            return None
        reader.require("/truth/angles", "/truth/normal", "/truth/ink_alpha", "/truth/contact_force")
        try:
            return cls._decode(reader)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise LogError(f"{reader.path}: malformed ground truth ({type(exc).__name__}: {exc})") from None

    @classmethod
    def _decode(cls, reader: RunLogReader) -> RecordedTruth:
        def last(topic: str) -> dict:
            return list(reader.messages(topic))[-1].data

        angles = last("/truth/angles")
        normal = np.array(last("/truth/normal")["normal_stage"], float).reshape(3)
        masks = {}
        for m in reader.messages("/truth/mist_mask"):
            try:
                png = base64.b64decode(m.data["data"], validate=True)
                shape = tuple(int(s) for s in m.data["shape"])
                masks[int(m.data["frame_index"])] = decode_image(png, shape, "uint8") > 0
            except (KeyError, TypeError, ValueError) as exc:
                raise LogError(f"{reader.path}: malformed mask on /truth/mist_mask at byte {m.offset}: "
                               f"{type(exc).__name__}: {exc}") from None
        alpha = last("/truth/ink_alpha")
        contact = last("/truth/contact_force")
        if len(contact["tcp"]) != len(contact["wrench"]):
            raise ValueError(f"/truth/contact_force has {len(contact['tcp'])} tcps for {len(contact['wrench'])} "
                             "wrenches")
        calls = [(str(t), np.array(w, float).reshape(6)) for t, w in zip(contact["tcp"], contact["wrench"])]
        reality = last("/truth/reality")["reality"] if "/truth/reality" in reader.topics else None
        if reality is not None and not isinstance(reality, dict):
            raise TypeError(f"/truth/reality holds {type(reality).__name__}, not a mapping")
        return cls(str(reader.path), (float(angles["azimuth_deg"]), float(angles["elevation_deg"])), normal, masks,
                   list(alpha["calls"]), alpha["final"], calls, reality)

    def normal_stage(self) -> np.ndarray:
        return self._normal.copy()

    def angles_deg(self) -> tuple[float, float]:
        return self._angles

    def mist_mask(self, frame) -> np.ndarray | None:
        mask = self._masks.get(frame.meta.get("index"))
        return None if mask is None else mask.copy()

    def ink_alpha_pct(self) -> float | None:
        if self._alpha_index >= len(self._alpha_calls):
            raise RecordedTruthError(f"{self.path}: /truth/ink_alpha: the trial asks for α_true a "
                                     f"{self._alpha_index + 1}th time; the recorded run asked "
                                     f"{len(self._alpha_calls)} times")
        value = self._alpha_calls[self._alpha_index]
        self._alpha_index += 1
        return value

    def contact_wrench(self, tcp: str = "wiper") -> np.ndarray:
        index = self._contact_index
        if index >= len(self._contact_calls):
            raise RecordedTruthError(f"{self.path}: /truth/contact_force: the trial asks for call #{index}; the "
                                     f"recorded run made {len(self._contact_calls)} calls")
        recorded_tcp, wrench = self._contact_calls[index]
        if recorded_tcp != tcp:
            raise RecordedTruthError(f"{self.path}: /truth/contact_force call #{index}: the trial asks tcp {tcp!r}, "
                                     f"the log has {recorded_tcp!r}")
        self._contact_index += 1
        return wrench.copy()

    def reality(self) -> dict | None:
        """The recorded run's drawn reality errors (None for a log from before the reality profile)."""
        return None if self._reality is None else dict(self._reality)

    @property
    def alpha_final_pct(self) -> float | None:
        """α_true at the end of the recorded run (%)."""
        return self._alpha_final
