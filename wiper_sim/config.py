"""The scenario schema: every parameter of a trial, typed, with its unit, its allowed range and the paper's default.

A scenario is a YAML file of nested sections (`plate: {material: glass}`); any value can be overridden with a
dotted key (`--set plate.azimuth_deg=20`). A file may `extends:` another (a path relative to itself). Unknown keys,
wrong types and out-of-range values raise `ScenarioError`, which names the file, the key, the value and what is
allowed, in one line; so do files that are not UTF-8 text or not YAML, and documents past the loader's bounds (file
size, nesting, nodes once aliases are expanded: MAX_* below). Every constant of the paper lives here, once, as a
default.
"""

from __future__ import annotations

import dataclasses
import json
import math
import reprlib
import stat
import types
import typing
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

# Photos that ship inside scikit-image's wheel (CC0 / public domain), so nothing downloads at run time.
BACKGROUND_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel")
INDOOR_PHOTOS = ("coffee", "astronaut", "camera")
OUTDOOR_PHOTOS = ("rocket", "chelsea", "grass")
BACKGROUNDS = ("none", *BACKGROUND_PHOTOS)


# Bounds on what a scenario document may be. A scenario is a few kB of YAML a dozen nodes deep at most; these keep
# a broken or hostile file (or --set value) from exhausting memory, time or Python's stack before it is refused.
MAX_FILE_BYTES = 1 << 20  # 1 MiB
MAX_DEPTH = 32  # nesting of mappings and sequences, aliases expanded
MAX_NODES = 100_000  # nodes once every alias is expanded (a "billion laughs" document has 10^9)
MAX_INT_CHARS = 1000  # an integer scalar's text (Python refuses to read or print more than 4300 digits)
MAX_EXTENDS = 32  # files in one `extends` chain
MAX_SWEEP_TRIALS = 10_000  # trials one sweep may expand to
MAX_NAME_CHARS = 100


def _unsafe_char(c: str) -> bool:
    """Characters that would break a one-line message or a file name: control characters (newline, tab, NUL, ...),
    line and paragraph separators and lone surrogates."""
    return unicodedata.category(c) in ("Cc", "Cs", "Zl", "Zp")


def _one_line(text: Any, limit: int = 400) -> str:
    """`text` as one printable line: unsafe characters escaped (\\n, \\x00, ...) and cut at `limit` characters."""
    text = str(text)
    if len(text) > limit:
        text = text[:limit] + "..."
    if any(_unsafe_char(c) for c in text):
        text = "".join(c.encode("unicode_escape", "backslashreplace").decode("ascii") if _unsafe_char(c) else c
                       for c in text)
    return text


class _ShortRepr(reprlib.Repr):
    """repr() that stays short for any value a YAML document can hold: long, nested, shared or self-referring
    containers are abbreviated, and integers too long to print in decimal are described."""

    def __init__(self):
        super().__init__()
        self.maxlevel, self.maxstring, self.maxlong, self.maxother = 3, 200, 40, 200
        self.maxlist = self.maxtuple = self.maxset = self.maxfrozenset = self.maxdict = 8

    def repr_int(self, x, level):
        try:
            return super().repr_int(x, level)
        except ValueError:  # more digits than sys.get_int_max_str_digits()
            return f"<an integer of {x.bit_length()} bits>"


_short_repr = _ShortRepr().repr


class ScenarioError(ValueError):
    """A scenario that cannot be run: says where (file, key), what (value) and what is allowed.

    The message is always one line: the value's repr is abbreviated, and control characters in the source, the key
    or the allowed text are escaped.
    """

    def __init__(self, source: str, key: str, value: Any, allowed: str):
        self.source, self.key, self.value, self.allowed = source, key, value, allowed
        shown = _short_repr(value) if not isinstance(value, str) or len(value) < 200 else repr(value[:200] + "...")
        super().__init__(f"{_one_line(source, 1000)}: {_one_line(key, 200)} = {_one_line(shown)}: "
                         f"{_one_line(allowed, 1000)}")


def param(default, *, unit: str = "", lo: float | None = None, hi: float | None = None,
          choices: tuple | None = None, doc: str = "", lo_open: bool = False, file_name: bool = False):
    """A schema field: its default, unit, inclusive range (or open lower bound) or choices, and a one-line doc;
    `file_name`: a string that becomes part of a file name (the default output folder)."""
    meta = {"unit": unit, "lo": lo, "hi": hi, "choices": choices, "doc": doc, "lo_open": lo_open,
            "file_name": file_name}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------- sections


@dataclass
class PlateConfig:
    material: str = param("mirror", choices=("mirror", "glass"), doc="the plate on the stage")
    azimuth_deg: float = param(0.0, unit="deg", lo=-60.0, hi=60.0, doc="stage azimuth θ (rotation about vertical)")
    elevation_deg: float = param(0.0, unit="deg", lo=-30.0, hi=30.0, doc="stage elevation φ (tilt, + faces up)")
    size_mm: float = param(300.0, unit="mm", lo=100.0, hi=600.0, doc="edge of the square plate")
    thickness_mm: float = param(3.0, unit="mm", lo=1.0, hi=10.0, doc="the paper used 3 mm mirror and glass")
    distance_mm: float = param(900.0, unit="mm", lo=700.0, hi=1000.0,
                               doc="horizontal distance from the robot base to the plate centre")
    height_mm: float = param(450.0, unit="mm", lo=350.0, hi=900.0,
                             doc="height of the plate centre above the floor (450: the wrist stays bent, away "
                                 "from its singularity, on the spray pose and the arcs)")
    mirror_reflectance: float = param(0.9, lo=0.0, hi=1.0, doc="MuJoCo reflectance of the mirror face")
    glass_alpha: float = param(0.12, lo=0.0, hi=0.6, doc="opacity of the glass plate as rendered")


@dataclass
class RoomConfig:
    temperature_c: float = param(23.0, unit="°C", lo=0.0, hi=45.0, doc="air and plate temperature")
    humidity_pct: float = param(50.0, unit="%", lo=0.0, hi=100.0, doc="relative humidity of the room air")


@dataclass
class CameraConfig:
    width: int = param(1280, unit="px", lo=64, hi=1920, doc="the paper's camera: HD 1280x720")
    height: int = param(720, unit="px", lo=48, hi=1080)
    fps: float = param(30.0, unit="1/s", lo=1.0, hi=120.0)
    fovy_deg: float = param(43.3, unit="deg", lo=20.0, hi=100.0, doc="vertical field of view (HD webcam: ~43°)")
    noise_std: float = param(2.0, unit="DN", lo=0.0, hi=50.0, doc="Gaussian read noise per 8-bit channel")
    exposure_ms: float = param(12.0, unit="ms", lo=0.0, hi=100.0, doc="exposure; motion blur spans it")
    motion_blur: bool = param(True, doc="blur along the image-space motion during the exposure")
    pose_latency_ms: float = param(0.0, unit="ms", lo=0.0, hi=200.0,
                                   doc="how much older than its image the arm pose paired with a frame is (an "
                                       "unsynchronised webcam: the image arrives late); 0 = synchronised")


@dataclass
class RenderConfig:
    profile: str = param("fast", choices=("fast", "quality"),
                         doc="fast: no multisampling or shadows; quality: 4x MSAA and shadows, for videos")


@dataclass
class PhysicsConfig:
    timestep_s: float = param(0.002, unit="s", lo=0.0002, hi=0.005, doc="MuJoCo step")
    control_rate_hz: float = param(100.0, unit="Hz", lo=10.0, hi=1000.0, doc="Cartesian set-point rate")
    joint_stiffness_nm_per_rad: float = param(1500.0, unit="N·m/rad", lo=10.0, hi=20000.0,
                                             doc="joint impedance stiffness (iiwa joint impedance mode)")
    joint_damping_ratio: float = param(0.9, lo=0.05, hi=2.0, doc="joint impedance damping ratio")


@dataclass
class ForceConfig:
    torque_noise_nm: float = param(0.1, unit="N·m", lo=0.0, hi=5.0, doc="joint torque sensor noise (std)")
    lowpass_hz: float = param(10.0, unit="Hz", lo=0.5, hi=500.0, doc="low-pass on the external torques")
    deadband_n: float = param(0.0, unit="N", lo=0.0, hi=5.0,
                              doc="force components below this read 0 (lbr_fri_ros2: 2 N; iiwa_stack: none)")
    pinv_damping: float = param(0.01, lo=0.0, hi=2.0,
                                doc="damping λ of pinv(J^T); lbr_fri_ros2 uses 0.2, which here loses ~40 % of f_z")


@dataclass
class HumidifierConfig:
    """The ultrasonic humidifier's plume: where its droplets land and how the wet air around it lingers."""

    range_mm: float = param(110.0, unit="mm", lo=0.0, hi=500.0, lo_open=True,
                            doc="deposition reaches zero at this nozzle-to-surface distance (paper: no mist "
                                "beyond ~100 mm, so the paper's r = 100 mm sits just inside the range)")
    falloff_exponent: float = param(2.0, lo=0.5, hi=8.0,
                                    doc="deposited fraction (1 - d/range)^k: droplets lost in flight, 0 at range")
    flow_ul_s: float = param(16.82, unit="µL/s", lo=0.0, hi=1000.0, lo_open=True,
                             doc="water the plume lands on a surface at the nozzle (d -> 0), full intensity "
                                 "(calibrated: a one-way pass under 2 s leaves nearly no visible mist)")
    ring_diameter_mm: float = param(6.0, unit="mm", lo=0.0, hi=50.0, doc="the donut-shaped outlet")
    ring_blur_mm: float = param(1.0, unit="mm", lo=0.1, hi=20.0, doc="width (1 sigma) of the ring's jet at the outlet")
    spread_half_angle_deg: float = param(2.5, unit="deg", lo=0.0, hi=60.0,
                                         doc="the plume's 2-sigma edge widens at this half-angle beyond the ring")
    plume_radius_mm: float = param(100.0, unit="mm", lo=1.0, hi=300.0,
                                   doc="radius (1 sigma) of the saturated air the plume spreads over the plate")
    plume_clear_time_s: float = param(1.0, unit="s", lo=0.01, hi=30.0,
                                      doc="time constant of that wet air clearing once the spray moves or stops")
    plume_saturation: float = param(1.0, lo=0.0, hi=1.0,
                                    doc="fraction of the room's vapour deficit the plume's air removes at its centre")


@dataclass
class MistConfig:
    """The water film on the plate: its grid, how it dries and when it scatters enough to be seen."""

    grid_mm: float = param(1.0, unit="mm", lo=0.1, hi=10.0, doc="film-thickness grid cell")
    mass_transfer_m_s: float = param(0.19078, unit="m/s", lo=0.0, hi=10.0, lo_open=True,
                                     doc="vapour mass-transfer coefficient of the droplet film at 20 °C "
                                         "(calibrated: the paper's cross vanishes ~6 s after spraying)")
    wet_bulb_fraction: float = param(1.0, lo=0.0, hi=1.0,
                                     doc="the drying film's temperature: T - f (T - T_wet_bulb)")
    drying_exponent: float = param(1.0 / 3.0, lo=0.0, hi=1.0,
                                   doc="dh/dt ∝ (h / 1 µm)^m: droplets dry at a rate ∝ their radius (m = 1/3)")
    opacity_onset_um: float = param(0.3, unit="µm", lo=0.0, hi=100.0,
                                    doc="films thinner than this do not scatter (too few, too small droplets)")
    opacity_scale_um: float = param(1.0, unit="µm", lo=0.001, hi=100.0,
                                    doc="opacity = 1 - exp(-(h - onset) / scale) above the onset")
    visible_opacity: float = param(0.2, lo=0.0, hi=1.0, lo_open=True,
                                   doc="a cell counts as visible mist (true mask) at this opacity or more")
    grain_std: float = param(0.2, lo=0.0, hi=1.0, doc="relative spread of the droplet speckle in the deposit")
    grain_size_mm: float = param(2.0, unit="mm", lo=0.05, hi=20.0, doc="size of a speckle (droplet cluster)")
    unevenness_std: float = param(0.08, lo=0.0, hi=0.5, doc="relative spread of the slow unevenness of the deposit")
    unevenness_scale_mm: float = param(15.0, unit="mm", lo=1.0, hi=200.0, doc="length scale of that unevenness")


@dataclass
class SprayConfig:
    distance_mm: float = param(100.0, unit="mm", lo=20.0, hi=300.0, doc="nozzle-to-plate distance r")
    arm_length_mm: float = param(50.0, unit="mm", lo=10.0, hi=120.0, doc="cross arm length 2l")
    one_way_time_s: float = param(2.5, unit="s", lo=0.2, hi=20.0, doc="one pass along an arm (paper: < 2 s fails)")
    reciprocations: int = param(3, lo=1, hi=10, doc="reciprocations per arm (paper: three)")


@dataclass
class ScanConfig:
    speed_mm_s: float = param(50.0, unit="mm/s", lo=1.0, hi=500.0, doc="v_wrist, circumferential speed")
    arc_deg: float = param(50.0, unit="deg", lo=2.0, hi=120.0, doc="β, total arc swept (centred on the start)")
    t_completion_s: float = param(6.0, unit="s", lo=0.5, hi=60.0, doc="T_completion: the scan must end before")
    elevation: bool = param(False, doc="also scan in elevation (the paper scanned azimuth only)")
    segmentation: str = param("diff", choices=("grabcut", "diff", "diff_grabcut"),
                              doc="misted-area extraction: the paper's GrabCut or the difference-based method")
    paper_segmentation: str = param("diff_grabcut", choices=("diff_grabcut", "grabcut", "diff"),
                                    doc="the masks the paper's estimator measures L on (the model estimator keeps "
                                        "`segmentation`): diff_grabcut = GrabCut at 1/4 scale seeded by the "
                                        "difference mask (~50 ms a frame), grabcut = GrabCut from the expected "
                                        "cross's rectangle (finds no cross on the mirror), diff = the difference")
    reference: str = param("scan", choices=("scan", "start"),
                           doc="mist-free references: a dry run of the scan before spraying (one per viewpoint), "
                               "or one frame from the start pose")
    fit_pose_latency: bool = param(False, doc="the model estimator also fits how much older than its image each "
                                              "frame's pose is (for a camera not synchronised with the arm)")
    accel_m_s2: float = param(0.5, unit="m/s²", lo=0.05, hi=10.0,
                              doc="tangential acceleration limit of the arcs (the iiwa allows far more; 0.5 keeps "
                                  "the mist-laden camera steady and makes 1.5 s the fastest 50-deg scan)")
    hold_s: float = param(0.5, unit="s", lo=0.0, hi=5.0,
                          doc="the camera holds the arc's end pose this long, still recording (dry run too): "
                              "the arm lags the commanded arc at scan speed and reaches its end only then")


@dataclass
class InkConfig:
    length_mm: float = param(150.0, unit="mm", lo=5.0, hi=400.0, doc="stain length along the wiping line")
    width_mm: float = param(20.0, unit="mm", lo=2.0, hi=200.0)
    area_initial_mm2: float = param(5000.0, unit="mm²", lo=1.0, hi=1e6, doc="A_initial as the paper writes it")
    centre_x_mm: float = param(0.0, unit="mm", lo=-300.0, hi=300.0, doc="stain centre on the plate, right")
    centre_y_mm: float = param(-60.0, unit="mm", lo=-300.0, hi=300.0, doc="stain centre on the plate, up")
    # The painted stain (sim/ink.py). The default stain's visible area is about 2800 mm² (150 x 20 mm, ragged), not
    # the paper's A_initial = 5000 mm²: area_initial_mm2 is used only in the paper's score formulas; the true alpha
    # comes from the field's own visible-area ratio.
    film_thickness_um: float = param(10.0, unit="µm", lo=0.1, hi=200.0,
                                     doc="median thickness of the loose (wet-wipeable) ink film as painted")
    density_variation: float = param(0.45, lo=0.0, hi=2.0,
                                     doc="log-normal sigma of the film thickness (brush strokes, bristle streaks)")
    edge_roughness_mm: float = param(1.5, unit="mm", lo=0.0, hi=10.0, doc="std of the hand-painted edge wobble")
    dried_fraction: float = param(0.5, lo=0.0, hi=1.0,
                                  doc="share of the stain where ink dried into the glass (brush-stroke cores)")
    dried_thickness_um: float = param(6.0, unit="µm", lo=0.0, hi=100.0,
                                      doc="thickness of that dried-in layer; removed dried_removal_ratio times slower")
    visible_thickness_um: float = param(1.2, unit="µm", lo=0.01, hi=50.0,
                                        doc="ink counts as visible (true coverage) at or above this thickness")
    optical_thickness_um: float = param(4.0, unit="µm", lo=0.1, hi=100.0,
                                        doc="opacity of the decal = 1 - exp(-thickness / this)")
    preston_k_um_per_kpa_mm: float = param(0.14, unit="µm/(kPa·mm)", lo=0.0, hi=10.0,
                                           doc="Preston coefficient: dh/dt = -k (p - p_pickup) |v|")
    pickup_pressure_kpa: float = param(0.1, unit="kPa", lo=0.0, hi=50.0,
                                       doc="below this pad pressure the cloth slips over the ink and lifts none")
    dried_removal_ratio: float = param(0.05, lo=0.0, hi=1.0,
                                       doc="Preston coefficient of the dried-in layer relative to the loose film")
    smear_fraction: float = param(0.15, lo=0.0, hi=1.0,
                                  doc="share of the lifted ink laid back down just behind the moving pad")
    smear_width_mm: float = param(3.0, unit="mm", lo=0.1, hi=50.0, doc="width of the smear strip behind the pad")


@dataclass
class WipeConfig:
    mode: str = param("regulated", choices=("unregulated", "regulated", "closed_loop"))
    band_min_n: float = param(3.0, unit="N", lo=0.0, hi=100.0, doc="F_n lower threshold (paper: 3.0 N)")
    band_max_n: float = param(8.0, unit="N", lo=0.0, hi=100.0, doc="F_n upper threshold (paper: 8.0 N)")
    force_limit_n: float = param(15.0, unit="N", lo=0.0, hi=200.0, lo_open=True, doc="stop and retract above")
    normal_error_deg: float | None = param(None, unit="deg", lo=0.0, hi=45.0,
                                           doc="unset: wipe along the estimated normal; else the true one turned by it")
    round_trips: int = param(3, lo=1, hi=50, doc="round trips along the line (paper: three)")
    speed_mm_s: float = param(50.0, unit="mm/s", lo=1.0, hi=300.0, doc="stroke speed")
    target_alpha_pct: float = param(95.0, unit="%", lo=0.0, hi=100.0, doc="closed loop: stop when α reaches it")
    stroke_budget: int = param(12, lo=1, hi=200, doc="closed loop: at most this many extra strokes")
    # How the wiping phase (trial/wiping.py) drives the arm; the robot's own choices, not the paper's numbers.
    cartesian_stiffness_n_per_m: float = param(1500.0, unit="N/m", lo=50.0, hi=5000.0,
                                               doc="Cartesian impedance of the tool while wiping (iiwa <= 5000)")
    rotational_stiffness_nm_per_rad: float = param(200.0, unit="N·m/rad", lo=5.0, hi=300.0,
                                                   doc="rotational Cartesian impedance while wiping (iiwa <= 300)")
    press_depth_mm: float = param(4.2, unit="mm", lo=0.0, hi=30.0,
                                  doc="unregulated: set-point depth beyond the first contact, held along the plane")
    contact_threshold_n: float = param(1.5, unit="N", lo=0.1, hi=20.0, lo_open=True,
                                       doc="approach: contact when the estimated F_n exceeds this")
    approach_speed_mm_s: float = param(10.0, unit="mm/s", lo=1.0, hi=100.0, doc="approach along the normal")
    standoff_mm: float = param(20.0, unit="mm", lo=2.0, hi=100.0, doc="approach starts this far from the plane")
    max_travel_mm: float = param(40.0, unit="mm", lo=1.0, hi=100.0,
                                 doc="approach: give up without contact after this travel; also the regulator's "
                                     "depth range around the first contact")
    regulator_gain_mm_s_per_n: float = param(6.0, unit="mm/(s·N)", lo=0.1, hi=100.0,
                                             doc="band regulator: depth speed per N of error beyond the hold zone")
    regulator_max_speed_mm_s: float = param(25.0, unit="mm/s", lo=1.0, hi=200.0, doc="band regulator: its limit")
    pad_length_mm: float = param(40.0, unit="mm", lo=5.0, hi=200.0, doc="the tool's pad along the stroke (tool x)")
    pad_width_mm: float = param(60.0, unit="mm", lo=5.0, hi=200.0, doc="the tool's pad across the stroke (tool y)")
    scoring_distance_mm: float = param(270.0, unit="mm", lo=100.0, hi=600.0,
                                       doc="the scoring view: camera distance from the stain along the normal")
    roi_margin_mm: float = param(25.0, unit="mm", lo=0.0, hi=150.0,
                                 doc="the scoring ROI: the nominal stain grown by this on the estimated plane")


@dataclass
class Scenario:
    name: str = param("default", file_name=True, doc="a short name for tables and file names")
    description: str = param("", doc="one line saying what the scenario shows")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="one seed per trial drives every random draw")
    background: str = param("none", choices=BACKGROUNDS, doc="wall behind the glass: none (plain) or a shipped photo")
    plate: PlateConfig = field(default_factory=PlateConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    force: ForceConfig = field(default_factory=ForceConfig)
    humidifier: HumidifierConfig = field(default_factory=HumidifierConfig)
    mist: MistConfig = field(default_factory=MistConfig)
    spray: SprayConfig = field(default_factory=SprayConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    ink: InkConfig = field(default_factory=InkConfig)
    wipe: WipeConfig = field(default_factory=WipeConfig)
    source: str = field(default="<defaults>", metadata={"internal": True})
    sweep: dict | None = field(default=None, metadata={"internal": True})

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out.pop("source")
        out.pop("sweep")
        return out


# Cross-field rules: (predicate on the scenario, key to blame, message).
def _cross_field_errors(s: Scenario) -> list[tuple[str, Any, str]]:
    errors = []
    if s.wipe.band_min_n >= s.wipe.band_max_n:
        errors.append(("wipe.band_min_n", s.wipe.band_min_n,
                       f"must be below wipe.band_max_n = {s.wipe.band_max_n} N"))
    if s.wipe.force_limit_n <= s.wipe.band_max_n:
        errors.append(("wipe.force_limit_n", s.wipe.force_limit_n,
                       f"must be above the band's upper threshold wipe.band_max_n = {s.wipe.band_max_n} N"))
    half_plate = s.plate.size_mm / 2.0
    for axis, centre, extent in (("x", s.ink.centre_x_mm, s.ink.length_mm), ("y", s.ink.centre_y_mm, s.ink.width_mm)):
        if abs(centre) + extent / 2.0 > half_plate:
            errors.append((f"ink.centre_{axis}_mm", centre,
                           f"the stain ({extent} mm across) must lie on the {s.plate.size_mm} mm plate: "
                           f"|centre| <= {half_plate - extent / 2.0:g} mm"))
    if s.camera.width * s.camera.height > 1920 * 1080:
        errors.append(("camera.width", s.camera.width, "camera resolution must fit the 1920x1080 framebuffer"))
    cells = (s.plate.size_mm / s.mist.grid_mm) ** 2
    if cells > 16e6:
        errors.append(("mist.grid_mm", s.mist.grid_mm,
                       f"a {s.plate.size_mm} mm plate at this cell gives {cells:.3g} cells; "
                       f"at most 1.6e7 fit in memory: grid_mm >= {s.plate.size_mm / 4000:g}"))
    return errors


# --------------------------------------------------------------------------------------------- loading


def _allowed_text(f: dataclasses.Field) -> str:
    meta = f.metadata
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if meta.get("choices"):
        return "allowed: " + ", ".join(map(str, meta["choices"]))
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        left = "(" if meta.get("lo_open") else "["
        return f"allowed: {left}{lo:g}, {hi:g}]{unit}"
    return f"allowed: any {f.type}"


def _base_type(annotation) -> tuple[type, bool]:
    """The scalar type of a field's annotation and whether None is allowed."""
    hint = eval(annotation, vars(typing)) if isinstance(annotation, str) else annotation
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        return non_none[0], True
    return hint, False


def _coerce(source: str, key: str, f: dataclasses.Field, value: Any):
    kind, optional = _base_type(f.type)
    if value is None:
        if optional:
            return None
        raise ScenarioError(source, key, value, f"a value is required; {_allowed_text(f)}")
    if kind is bool:
        if not isinstance(value, bool):
            raise ScenarioError(source, key, value, "must be true or false")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, key, value, f"must be an integer; {_allowed_text(f)}")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(source, key, value, f"must be a number; {_allowed_text(f)}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond 1.8e308
            raise ScenarioError(source, key, value, f"too large for a number; {_allowed_text(f)}") from None
        if not math.isfinite(value):
            raise ScenarioError(source, key, value, f"must be finite; {_allowed_text(f)}")
    elif kind is str:
        if not isinstance(value, str):
            raise ScenarioError(source, key, value, f"must be a string; {_allowed_text(f)}")
        if any(_unsafe_char(c) for c in value):
            raise ScenarioError(source, key, value, "must be one line of text: no newlines, tabs or other control "
                                "characters")
        if f.metadata.get("file_name") and (not value or len(value) > MAX_NAME_CHARS or "/" in value
                                            or "\\" in value or value in (".", "..")):
            raise ScenarioError(source, key, value, f"must be usable as a file name: 1 to {MAX_NAME_CHARS} "
                                "characters, no / or \\, not . or ..")
    meta = f.metadata
    if meta.get("choices") and value not in meta["choices"]:
        raise ScenarioError(source, key, value, _allowed_text(f))
    if kind in (int, float):
        lo, hi = meta.get("lo"), meta.get("hi")
        below = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
        if below or (hi is not None and value > hi):
            raise ScenarioError(source, key, value, _allowed_text(f))
    return value


def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}


def _is_section(f: dataclasses.Field) -> bool:
    return isinstance(f.default_factory, type) and dataclasses.is_dataclass(f.default_factory)


def _apply(target, data: dict, source: str, prefix: str = "") -> None:
    """Write `data` (nested dicts) into the dataclass `target`, validating every leaf."""
    if not isinstance(data, dict):
        raise ScenarioError(source, prefix.rstrip(".") or "<top level>", data, "must be a mapping of keys to values")
    known = _fields(type(target))
    for name, value in data.items():
        key = f"{prefix}{name}"
        if name not in known:
            raise ScenarioError(source, key, value, "unknown key; allowed: " + ", ".join(sorted(known)))
        f = known[name]
        if _is_section(f):
            _apply(getattr(target, name), value, source, key + ".")
        else:
            setattr(target, name, _coerce(source, key, f, value))


def schema_keys() -> dict[str, dataclasses.Field]:
    """Every settable dotted key with its field (for --set, sweeps and documentation)."""
    out: dict[str, dataclasses.Field] = {}

    def walk(cls, prefix):
        for name, f in _fields(cls).items():
            if _is_section(f):
                walk(f.default_factory, f"{prefix}{name}.")
            else:
                out[prefix + name] = f

    walk(Scenario, "")
    return out


# --------------------------------------------------------------------------------------------- reading YAML


class _RefusedYAML(yaml.MarkedYAMLError):
    """A YAML document the loader will not build: beyond one of the bounds above, or a scalar its tag cannot read."""


def _guard_scalar(construct, what: str):
    """Wrap one of SafeConstructor's scalar constructors. On malformed scalars PyYAML raises ValueError (`!!int abc`,
    `0b_`, `2001-02-30`, a 5000-digit integer), IndexError (`!!int ''`), KeyError (`!!bool maybe`) or AttributeError
    (`!!timestamp x`) rather than a YAMLError; those become a marked error naming the scalar."""

    def method(self, node):
        if what == "an integer" and isinstance(node.value, str) and len(node.value) > MAX_INT_CHARS:
            raise _RefusedYAML(None, None, f"an integer written with {len(node.value)} characters is too large to "
                               f"read (at most {MAX_INT_CHARS})", node.start_mark)
        try:
            return construct(self, node)
        except (ValueError, IndexError, KeyError, AttributeError):
            tag = node.tag.replace("tag:yaml.org,2002:", "!!")
            raise _RefusedYAML(None, None, f"cannot read {_short_repr(node.value)} as {what} ({tag})",
                               node.start_mark) from None

    return method


class _BoundedLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses, before building anything, documents nested deeper than MAX_DEPTH (PyYAML's
    composer recurses, and would end in a RecursionError), with more than MAX_NODES nodes once aliases are expanded
    (safe_load shares aliased nodes, but everything that walks the result expands them), or whose aliases refer to
    their own anchor; and that reads malformed numbers and dates as marked errors."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _RefusedYAML(None, None, f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    construct_yaml_int = _guard_scalar(yaml.SafeLoader.construct_yaml_int, "an integer")
    construct_yaml_float = _guard_scalar(yaml.SafeLoader.construct_yaml_float, "a number")
    construct_yaml_bool = _guard_scalar(yaml.SafeLoader.construct_yaml_bool, "true or false")
    construct_yaml_timestamp = _guard_scalar(yaml.SafeLoader.construct_yaml_timestamp, "a date")


for _tag, _method in (("bool", "construct_yaml_bool"), ("int", "construct_yaml_int"),
                      ("float", "construct_yaml_float"), ("timestamp", "construct_yaml_timestamp")):
    _BoundedLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", getattr(_BoundedLoader, _method))


def _check_node_graph(root: yaml.Node) -> None:
    """Refuse a composed document whose aliases refer to their own anchor, or that expands (every alias replaced by
    a copy of its anchor) to more than MAX_NODES nodes or MAX_DEPTH levels. Iterative, each node visited once."""
    size: dict[int, int] = {}
    height: dict[int, int] = {}
    open_nodes: set[int] = set()  # the nodes whose children are being visited: the current path from the root
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]

    def children(node):
        if isinstance(node, yaml.SequenceNode):
            return node.value
        if isinstance(node, yaml.MappingNode):
            return [n for pair in node.value for n in pair]
        return []

    while stack:
        node, finished = stack.pop()
        key = id(node)
        if finished:
            open_nodes.discard(key)
            kids = children(node)
            size[key] = 1 + sum(size[id(k)] for k in kids)
            height[key] = 1 + max((height[id(k)] for k in kids), default=0)
            if size[key] > MAX_NODES:
                raise _RefusedYAML(None, None, f"more than {MAX_NODES} nodes once its aliases are expanded",
                                   node.start_mark)
            if height[key] > MAX_DEPTH:
                raise _RefusedYAML(None, None, f"nested deeper than {MAX_DEPTH} levels once its aliases are "
                                   "expanded", node.start_mark)
            continue
        if key in size:
            continue
        if key in open_nodes:
            raise _RefusedYAML(None, None, "an alias refers to the collection it is part of", node.start_mark)
        open_nodes.add(key)
        stack.append((node, True))
        stack.extend((k, False) for k in children(node) if id(k) not in size)


def _load_yaml(text: str) -> Any:
    """yaml.safe_load within the bounds of _BoundedLoader; raises yaml.YAMLError (a _RefusedYAML past a bound)."""
    loader = _BoundedLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_node_graph(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _yaml_problem(exc: yaml.YAMLError, text: str) -> tuple[str, bool, str]:
    """(where, refused, what) for a YAML error: 'line L, column C', whether it is past one of the loader's bounds
    (rather than not YAML at all) and PyYAML's problem."""
    if isinstance(exc, yaml.reader.ReaderError):  # a character YAML does not allow (NUL, other control characters)
        line = text.count("\n", 0, exc.position) + 1
        column = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        char = f"#x{exc.character:04x}" if isinstance(exc.character, int) else repr(exc.character)
        return (f"line {line}, column {column}", False,
                f"character {char} is not allowed: no control characters other than tab and newline")
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None) or exc.__class__.__name__
    return where, isinstance(exc, _RefusedYAML), problem


def parse_override(text: str, source: str = "--set") -> tuple[str, Any]:
    """`key=value` with the value read as YAML (so 20 is a number, true a bool, null unset)."""
    if "=" not in text:
        raise ScenarioError(source, text, text, "expected KEY=VALUE, e.g. plate.azimuth_deg=20")
    key, raw = text.split("=", 1)
    key = key.strip()
    if key not in schema_keys():
        raise ScenarioError(source, key, raw, "unknown key; see `wiper-sim keys` for the list")
    try:
        value = _load_yaml(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        where, refused, problem = _yaml_problem(exc, raw)
        raise ScenarioError(source, key, raw, f"{'refused' if refused else 'not a YAML value'} ({where}): "
                            f"{problem}") from None
    return key, value


def flatten(data: dict, prefix: str = "", *, lists_as_json: bool = False) -> dict:
    """Nested dicts to dotted keys ({'plate': {'azimuth_deg': 20}} -> {'plate.azimuth_deg': 20}); the inverse of
    `nest`. With `lists_as_json` (for flat tables), lists and tuples become JSON text and an empty dict "{}"."""
    out: dict = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and (value or not lists_as_json):
            out.update(flatten(value, name + ".", lists_as_json=lists_as_json))
        elif isinstance(value, dict):
            out[name] = "{}"
        elif lists_as_json and isinstance(value, (list, tuple)):
            out[name] = json.dumps(value, allow_nan=False)
        else:
            out[name] = value
    return out


def nest(dotted: dict[str, Any]) -> dict:
    """{'plate.azimuth_deg': 20} -> {'plate': {'azimuth_deg': 20}}."""
    out: dict = {}
    for key, value in dotted.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _read_text(path: Path, source_for_errors: str) -> str:
    """The file's text: a regular file of at most MAX_FILE_BYTES, UTF-8."""
    try:
        info = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        raise ScenarioError(source_for_errors, "file", str(path), "no such scenario file") from None
    except OSError as exc:  # too long a name, a symlink loop, no permission on a folder above it
        raise ScenarioError(source_for_errors, "file", str(path), f"cannot be read: {exc.strerror}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ScenarioError(source_for_errors, "file", str(path), "is a folder, not a scenario file")
    if not stat.S_ISREG(info.st_mode):
        raise ScenarioError(source_for_errors, "file", str(path),
                            "not a regular file (a device, a pipe or a socket); a scenario is a YAML file")
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(source_for_errors, "file", str(path), f"cannot be read: {exc.strerror}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(str(path), "<file>", f"more than {MAX_FILE_BYTES} bytes",
                            f"a scenario file is at most {MAX_FILE_BYTES // 2**20} MiB of YAML")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ScenarioError(str(path), "<yaml>", f"byte 0x{raw[exc.start]:02x} at line {line}, column {column}",
                            "not UTF-8 text; a scenario must be a UTF-8 YAML file") from None


def _read_yaml(path: Path, source_for_errors: str) -> dict:
    text = _read_text(path, source_for_errors)
    try:
        data = _load_yaml(text)
    except yaml.YAMLError as exc:
        where, refused, problem = _yaml_problem(exc, text)
        raise ScenarioError(str(path), "<yaml>", where,
                            f"{'refused' if refused else 'not valid YAML'}: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(str(path), "<top level>", type(data).__name__, "a scenario must be a YAML mapping")
    return data


def _resolve(path: Path, source: str, key: str, shown: Any) -> Path:
    try:
        return path.resolve()
    except ValueError:  # an embedded NUL byte
        raise ScenarioError(source, key, shown, "not a usable path (it holds a NUL byte)") from None
    except OSError as exc:
        raise ScenarioError(source, key, shown, f"not a usable path: {exc.strerror}") from None


def _load_layers(path: Path, seen: tuple[Path, ...] = ()) -> list[tuple[str, dict]]:
    """The file and the files it extends, base first, as (source, data) pairs."""
    path = _resolve(path, str(seen[-1]) if seen else "scenario", "extends" if seen else "file", str(path))
    if path in seen:
        chain = " -> ".join(str(p) for p in (*seen, path))
        raise ScenarioError(str(path), "extends", chain, "scenarios must not extend each other in a loop")
    data = _read_yaml(path, str(seen[-1]) if seen else "scenario")
    layers: list[tuple[str, dict]] = []
    parent = data.pop("extends", None)
    if parent is not None:
        if not isinstance(parent, str) or not parent.strip():
            raise ScenarioError(str(path), "extends", parent, "must be the path of another scenario file")
        if len(seen) + 1 >= MAX_EXTENDS:
            raise ScenarioError(str(path), "extends", parent,
                                f"at most {MAX_EXTENDS} scenario files in one extends chain")
        layers = _load_layers((path.parent / parent), (*seen, path))
    layers.append((str(path), data))
    return layers


def load_scenario(path: str | Path | None = None, overrides: list[str] | dict | None = None) -> Scenario:
    """The scenario in `path` (defaults if None), its `extends` chain applied first, then `overrides`."""
    scenario = Scenario()
    sweep: dict | None = None
    if path is not None:
        for source, data in _load_layers(Path(path)):
            data = dict(data)
            if "sweep" in data:
                sweep = data.pop("sweep")
                _check_sweep(source, sweep)
            _apply(scenario, data, source)
            scenario.source = source
    if overrides:
        items = overrides.items() if isinstance(overrides, dict) else (parse_override(o) for o in overrides)
        for key, value in items:
            if key not in schema_keys():
                raise ScenarioError("--set", key, value, "unknown key; see `wiper-sim keys` for the list")
            _apply(scenario, nest({key: value}), "--set")
    scenario.sweep = sweep
    validate(scenario)
    return scenario


def validate(scenario: Scenario) -> Scenario:
    """Raise ScenarioError for the first cross-field rule the scenario breaks."""
    for key, value, allowed in _cross_field_errors(scenario):
        raise ScenarioError(scenario.source, key, value, allowed)
    return scenario


def _check_sweep(source: str, sweep: Any) -> None:
    """A sweep is `grid: {key: [values]}` and/or `list: [{key: value}, ...]`; each key must exist."""
    if not isinstance(sweep, dict) or not sweep:
        raise ScenarioError(source, "sweep", sweep, "must be a mapping with `grid` and/or `list`")
    keys = schema_keys()
    grid, rows = sweep.get("grid") or {}, sweep.get("list") or []
    n = 0  # the trials it expands to (a malformed grid or list is refused below)
    if isinstance(grid, dict) and isinstance(rows, list):
        n = math.prod(len(v) if isinstance(v, list) else 1 for v in grid.values()) * max(1, len(rows))
    if n > MAX_SWEEP_TRIALS:
        raise ScenarioError(source, "sweep", f"{n} trials", f"a sweep expands to at most {MAX_SWEEP_TRIALS} trials")
    for part, body in sweep.items():
        if part == "grid":
            if not isinstance(body, dict) or not body:
                raise ScenarioError(source, "sweep.grid", body, "must map keys to non-empty lists of values")
            for key, values in body.items():
                if key not in keys:
                    raise ScenarioError(source, f"sweep.grid.{key}", values, "unknown key")
                if not isinstance(values, list) or not values:
                    raise ScenarioError(source, f"sweep.grid.{key}", values, "must be a non-empty list")
        elif part == "list":
            if not isinstance(body, list) or not body:
                raise ScenarioError(source, "sweep.list", body, "must be a non-empty list of {key: value} mappings")
            for i, item in enumerate(body):
                if not isinstance(item, dict):
                    raise ScenarioError(source, f"sweep.list[{i}]", item, "must be a mapping of keys to values")
                for key in item:
                    if key not in keys:
                        raise ScenarioError(source, f"sweep.list[{i}].{key}", item[key], "unknown key")
        else:
            raise ScenarioError(source, f"sweep.{part}", body, "unknown sweep part; allowed: grid, list")
