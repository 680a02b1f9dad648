"""The scenario's sections and fields: every parameter of a trial, typed, with its unit, its allowed range and the
paper's default (`param`); the cross-field rules."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from wiper_sim.config.fields import param
from wiper_sim.config.calibration import CalibrationConfig
from wiper_sim.config.force_profiles import (DEADBAND_FORMS, ESTIMATE_GAIN_RANGE, ESTIMATE_OFFSET_RANGE_N,
                                             ESTIMATE_POINTS, FORCE_PROFILES)
from wiper_sim.config.reality import RealityConfig, reality_errors

# Photos that ship inside scikit-image's wheel (CC0 / public domain), so nothing downloads at run time.
BACKGROUND_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel")
INDOOR_PHOTOS = ("coffee", "astronaut", "camera")
OUTDOOR_PHOTOS = ("rocket", "chelsea", "grass")
BACKGROUNDS = ("none", *BACKGROUND_PHOTOS)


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
    """The joint-torque force estimate (sim/arm.py) as one robot stack gives it (config/force_profiles.py).

    The estimate keys left unset (None) take `profile`'s value; a key set explicitly wins."""

    profile: str = param("twin", choices=FORCE_PROFILES,
                         doc="whose estimated wrench: twin (λ 0.01, no deadband, at the tcp), iiwa_stack (Sunrise; "
                             "assumed as twin), lbr_fri_ros2 (λ 0.2, soft 2 N / 0.5 N·m deadband, at the flange)")
    torque_noise_nm: float = param(0.1, unit="N·m", lo=0.0, hi=5.0, doc="joint torque sensor noise (std)")
    lowpass_hz: float | None = param(None, unit="Hz", lo=0.5, hi=500.0,
                                     doc="low-pass on the external torques; unset: the profile's (10 Hz for all)")
    deadband_n: float | None = param(None, unit="N", lo=0.0, hi=5.0,
                                     doc="force deadband per component; unset: the profile's (lbr_fri_ros2 2 N, "
                                         "else 0)")
    deadband_nm: float | None = param(None, unit="N·m", lo=0.0, hi=2.0,
                                      doc="torque deadband per component; unset: the profile's (lbr_fri_ros2 "
                                          "0.5 N·m, else 0)")
    deadband_form: str | None = param(None, choices=DEADBAND_FORMS,
                                      doc="hard: below the deadband reads 0, above passes; soft: above it the "
                                          "deadband is subtracted (lbr_fri_ros2); unset: the profile's")
    pinv_damping: float | None = param(None, lo=0.0, hi=2.0,
                                       doc="damping λ of pinv(Jᵀ); unset: the profile's (twin, iiwa_stack 0.01; "
                                           "lbr_fri_ros2 0.2, which loses a share of f_z: see docs/hardware.md)")
    estimate_point: str | None = param(None, choices=ESTIMATE_POINTS,
                                       doc="where the Jacobian (and the deadband) acts: tcp, or flange (then moved "
                                           "to the tcp as the hardware adapter does); unset: the profile's")
    calibrate_gain: bool | None = param(None, doc="regulated wiping calibrates the estimate against the Cartesian "
                                                  "impedance's spring at first contact (trial/force_calibration.py); "
                                                  "unset: the profile's (lbr_fri_ros2 true, else false)")
    estimate_gain: float | None = param(None, lo=ESTIMATE_GAIN_RANGE[0], hi=ESTIMATE_GAIN_RANGE[1],
                                        doc="a stated calibration F_est = gain · F_n + offset, measured against a "
                                            "scale (docs/hardware.md 1b): wiping uses it and fits nothing; set "
                                            "with force.estimate_offset_n, or neither (unset: no stated map)")
    estimate_offset_n: float | None = param(None, unit="N", lo=ESTIMATE_OFFSET_RANGE_N[0],
                                            hi=ESTIMATE_OFFSET_RANGE_N[1],
                                            doc="the stated calibration's offset (lbr_fri_ros2: about -2 N, its soft "
                                                "deadband); set with force.estimate_gain, or neither")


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
    eddy_scale_fraction: float = param(
        0.4, lo=0.05, hi=2.0,
        doc="physical grain (reality.mist_grain = physical): its correlation length, the plume's eddy (integral) "
            "scale, as a fraction of the plume's half-width at half maximum at the plate (spray.distance_mm); a "
            "round jet's integral scale is about 0.4 of its half-width (docs/reality.md): 2.7 mm at r = 100 mm")
    grain_cutoff_mm: float = param(
        0.4, unit="mm", lo=0.05, hi=20.0,
        doc="physical grain: the smallest scale the deposit carries, the plume's Kolmogorov scale "
            "eddy scale x Re^(-3/4) (Re ~ 14 at the plate: 0.4 mm); the grain has no power at wavenumbers above "
            "1/cutoff rad/mm (wavelengths under 2 pi cutoff, 2.5 mm)")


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
    """The painted stain and its removal (sim/ink.py). Which constants are fitted, and on what: see WipeConfig's
    docstring (calibration on seeds 0-2, validation on seeds 10-19); the ink's own constants were set once, on
    seeds 0-2, before the tufted pad (sim/ink.py's calibration paragraph) and were not refitted for it."""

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
    """The wiping phase (trial/wiping.py).

    Calibration apart from validation (benchmarks/wiping.py; glass, the true normal turned by 5.8°, three round
    trips, camera 1280x720, the camera's α as the paper scores it):
    - fitted: `press_depth_mm` only, the one constant that sets the unregulated/regulated gap (the regulated
      wipe never uses it). Observation: the paper's unregulated α, 45.2 %. Seeds 0-2 only. Measured (mean of seeds
      0-2; 2.0 and 3.0 mm on seed 0 alone: 27.8 and 36.4 %): 3.7 mm 44.6 %, 3.9 mm 46.4 %, 4.2 mm (the value
      before the tufted pad) 47.7 % (while the scoring view was being reworked); chosen 3.8 mm: 45.2 % with the
      final code. The regulated α on the same seeds, from constants not fitted to it: 52.2 % (paper 52.2 %).
    - chosen, not fitted to α: `regulator_hold_fraction` 0.15 (was 0.3, the BandRegulator's default) to bring the
      within-stroke force swing (force_sawtooth_std_n) under 0.5 N on seed 1 (0.54 -> 0.39 N; α moved < 0.1 point).
    - validated on seeds 10-19 (no fit touches them): benchmarks/results/wiping.json `validation`.
    """

    mode: str = param("regulated", choices=("unregulated", "regulated", "closed_loop"))
    band_min_n: float = param(3.0, unit="N", lo=0.0, hi=100.0, doc="F_n lower threshold (paper: 3.0 N)")
    band_max_n: float = param(8.0, unit="N", lo=0.0, hi=100.0, doc="F_n upper threshold (paper: 8.0 N)")
    force_limit_n: float = param(15.0, unit="N", lo=0.0, hi=200.0, lo_open=True, doc="stop and retract above")
    normal_error_deg: float | None = param(None, unit="deg", lo=0.0, hi=45.0,
                                           doc="unset: wipe along the estimated normal; else the true one turned by it")
    max_estimate_uncertainty_deg: float = param(
        6.0, unit="deg", lo=0.0, hi=45.0,
        doc="an invalid model estimate whose only fault is its stated 1-sigma (over the estimator's bound) is still "
            "wiped along up to this 1-sigma, before the paper's estimate; 0: only valid estimates")
    probe_unsure_estimate: bool = param(
        True, doc="where the trial wipes along the paper's estimate (the model gave no usable fit), touch the plate "
                  "at three points first and wipe along the plane through them, as closed_loop does")
    probe_clearance_tilt_deg: float = param(
        35.0, unit="deg", lo=0.0, hi=60.0,
        doc="those touches start far enough out to clear a plate tilted this far from the paper's estimate (on the "
            "twin it errs up to ~33 deg at the wide poses); a plate tilted farther can trip wipe.force_limit_n")
    round_trips: int = param(3, lo=1, hi=50, doc="round trips along the line (paper: three)")
    speed_mm_s: float = param(50.0, unit="mm/s", lo=1.0, hi=300.0, doc="stroke speed")
    target_alpha_pct: float = param(95.0, unit="%", lo=0.0, hi=100.0, doc="closed loop: stop when α reaches it")
    stroke_budget: int = param(12, lo=1, hi=200, doc="closed loop: at most this many extra strokes")
    # How the wiping phase (trial/wiping.py) drives the arm; the robot's own choices, not the paper's numbers.
    cartesian_stiffness_n_per_m: float = param(1500.0, unit="N/m", lo=50.0, hi=5000.0,
                                               doc="Cartesian impedance of the tool while wiping (iiwa <= 5000)")
    rotational_stiffness_nm_per_rad: float = param(200.0, unit="N·m/rad", lo=5.0, hi=300.0,
                                                   doc="rotational Cartesian impedance while wiping (iiwa <= 300)")
    press_depth_mm: float = param(3.8, unit="mm", lo=0.0, hi=30.0,
                                  doc="unregulated: set-point depth beyond the first contact, held along the plane "
                                      "(fitted on seeds 0-2 to the paper's unregulated 45.2 %: see the docstring)")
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
    regulator_hold_fraction: float = param(0.15, lo=0.0, hi=1.0,
                                           doc="band regulator: the depth holds while |F_n - band middle| is within "
                                               "this fraction of the band's half width")
    pad_length_mm: float = param(40.0, unit="mm", lo=5.0, hi=200.0, doc="the tool's pad along the stroke (tool x)")
    pad_width_mm: float = param(60.0, unit="mm", lo=5.0, hi=200.0, doc="the tool's pad across the stroke (tool y)")
    scoring_distance_mm: float = param(270.0, unit="mm", lo=100.0, hi=600.0,
                                       doc="the scoring view: camera distance from the stain along the normal")
    roi_margin_mm: float = param(25.0, unit="mm", lo=0.0, hi=150.0,
                                 doc="the scoring ROI: the nominal stain grown by this on the estimated plane")


@dataclass
class Scenario:
    name: str = param("default", file_name=True, doc="a short name for tables and file names")
    description: str = param("", doc="what the scenario shows (free text; may span lines)")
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
    reality: RealityConfig = field(default_factory=RealityConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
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
    stated = {"force.estimate_gain": s.force.estimate_gain, "force.estimate_offset_n": s.force.estimate_offset_n}
    if sum(v is None for v in stated.values()) == 1:
        key, value = next((k, v) for k, v in stated.items() if v is not None)
        other = next(k for k, v in stated.items() if v is None)
        errors.append((key, value, f"a stated force calibration needs both force.estimate_gain and "
                                   f"force.estimate_offset_n: set {other} too, or neither"))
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
    errors += reality_errors(s)
    return errors
