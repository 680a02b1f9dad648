"""How long a sweep's trial may run before it is stopped and recorded as `timeout` (`--trial-timeout`).

The default is per trial, from its scenario: a generous multiple of how long the trial simulates, so that only a
trial that hangs (a stuck GL context, a solver that never converges) reaches it, never a slow healthy one.

    estimated_sim_s(scenario)     the simulated seconds of approach, reference scan, spray, scan and wiping,
                                  from the scenario's own durations and speeds (an upper estimate: 87 s for
                                  paper_protocol, which simulates 74.8 s; 52 s for its small test variant, 38.4 s)
    default_timeout_s(scenario)   max(600 s, 20 s of wall time per estimated simulated second, times how much slower
                                  than the default a smaller physics step or a larger camera makes a step)

Why 20: a paper_protocol trial runs at 0.37 s of wall time per simulated second alone on a 2-core machine
(benchmarks/results/sweep.json: 27.7 s for 74.8 s), 0.48 at 320x180, and 1.04 with another trial beside it on
those 2 shared cores; 20 leaves more than 19x over the slowest of these, and the floor of 600 s more still for a
short trial. The two cost factors only ever raise the limit: physics steps scale with 0.002 s / physics.timestep_s
and rendering with the pixels per second against the paper's 1280x720 at 30 fps.
"""

from __future__ import annotations

from typing import Iterable

from wiper_sim.config import Scenario

MIN_TIMEOUT_S = 600.0
WALL_PER_SIM_S = 20.0
_DEFAULT_STEP_S = 0.002
_DEFAULT_PIXEL_RATE = 1280 * 720 * 30.0
_OVERHEAD_SIM_S = 5.0  # approach, moves between the phases
_WIPE_OVERHEAD_SIM_S = 10.0  # the scoring views, the retract


def estimated_sim_s(scenario: Scenario) -> float:
    """Simulated seconds the trial takes, estimated from the scenario (approach, scans, spray, wiping)."""
    s = scenario
    scans = (2 if s.scan.reference == "scan" else 1) * (2 if s.scan.elevation else 1)  # the dry run, then the scan
    scan = scans * (s.scan.t_completion_s + s.scan.hold_s)  # a scan must end before T_completion
    spray = 2 * s.spray.reciprocations * 2 * s.spray.one_way_time_s  # two arms, there and back per reciprocation
    stroke = (s.ink.length_mm + s.wipe.pad_length_mm) / s.wipe.speed_mm_s
    strokes = 2 * s.wipe.round_trips + (s.wipe.stroke_budget if s.wipe.mode == "closed_loop" else 0)
    approach = (s.wipe.standoff_mm + s.wipe.max_travel_mm) / s.wipe.approach_speed_mm_s
    return _OVERHEAD_SIM_S + scan + spray + strokes * stroke + approach + _WIPE_OVERHEAD_SIM_S


def _cost_factor(scenario: Scenario) -> float:
    """How much slower than the default scenario a simulated second is, at most (>= 1)."""
    step = _DEFAULT_STEP_S / scenario.physics.timestep_s
    pixels = scenario.camera.width * scenario.camera.height * scenario.camera.fps / _DEFAULT_PIXEL_RATE
    return max(1.0, step) * max(1.0, pixels)


def default_timeout_s(scenario: Scenario) -> float:
    """The trial's default limit in wall-clock seconds (whole seconds)."""
    return float(round(max(MIN_TIMEOUT_S, WALL_PER_SIM_S * estimated_sim_s(scenario) * _cost_factor(scenario))))


def parse_timeout(text: str) -> float | str | None:
    """`--trial-timeout`: "auto" (the default per trial), "0" or "none" (no limit), or positive seconds."""
    word = str(text).strip().lower()
    if word == "auto":
        return "auto"
    if word in ("none", "off", "0", "0.0"):
        return None
    value = float(word)  # ValueError for anything else
    if not value > 0 or value == float("inf"):
        raise ValueError(f"{text}: a positive number of seconds, 0 or none")
    return value


def trial_limits(trials: Iterable, trial_timeout: float | str | None = "auto") -> dict[str, float | None]:
    """Each trial's limit by id: its default for "auto", none for None or 0, else `trial_timeout` seconds."""
    if trial_timeout == "auto":
        return {t.id: default_timeout_s(t.scenario) for t in trials}
    if isinstance(trial_timeout, str):
        raise ValueError(f"trial_timeout {trial_timeout!r}: 'auto', None, 0 or positive seconds")
    limit = float(trial_timeout) if trial_timeout else None
    if limit is not None and limit < 0:
        raise ValueError(f"trial_timeout {trial_timeout}: at least 0 seconds")
    return {t.id: limit for t in trials}
