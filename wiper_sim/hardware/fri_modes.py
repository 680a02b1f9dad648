"""How `LbrFriRos2Arm` serves a trial's control mode on an FRI session whose control mode is fixed (no ROS here).

The LBRServer app fixes FRI's control mode for the whole session and the client command mode is JOINT_POSITION,
so a `set_control_mode` request is served, not switched (`serve`):

| asked \\ session    | POSITION_CONTROL (0)       | JOINT_IMPEDANCE_CONTROL (2)   | CARTESIAN_IMPEDANCE_CONTROL (1) |
|---------------------|----------------------------|-------------------------------|---------------------------------|
| position            | native                     | streaming (the joint spring)  | streaming (the Cartesian spring)|
| joint_impedance     | streaming (stiff)          | native                        | streaming (the Cartesian spring)|
| cartesian_impedance | host admittance (K asked)  | host admittance, in series    | native, if K equals the cell's  |
|                     |                            | with the joint spring         | robot.cartesian_stiffness       |

"Streaming" streams the set-points' joint positions into whatever spring the session has; "host admittance" emulates
the asked Cartesian spring from the estimated wrench (hardware/admittance.py). Refused (ControlModeError,
before anything moves): a session in NO_CONTROL (3) or an unknown mode (nothing can be commanded); Cartesian
impedance on a CARTESIAN_IMPEDANCE_CONTROL session when the cell file states no `robot.cartesian_stiffness` or one
that differs from the asked (the force calibration and the regulator rely on K: a silently different spring would
press with another force); an emulated spring whose stiffness is not positive and finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiper_sim.hardware.admittance import stiffness_diagonal
from wiper_sim.hardware.rosbridge import ControlModeError
from wiper_sim.robot.interfaces import CartesianSpring, CartesianStiffness, ControlMode

POSITION_CONTROL, CARTESIAN_IMPEDANCE_CONTROL, JOINT_IMPEDANCE_CONTROL, NO_CONTROL = 0, 1, 2, 3
FRI_CONTROL_MODES = {POSITION_CONTROL: "POSITION_CONTROL", CARTESIAN_IMPEDANCE_CONTROL: "CARTESIAN_IMPEDANCE_CONTROL",
                     JOINT_IMPEDANCE_CONTROL: "JOINT_IMPEDANCE_CONTROL", NO_CONTROL: "NO_CONTROL"}
FRI_CONTROL_MODE_OF = {ControlMode.POSITION: POSITION_CONTROL,
                       ControlMode.CARTESIAN_IMPEDANCE: CARTESIAN_IMPEDANCE_CONTROL,
                       ControlMode.JOINT_IMPEDANCE: JOINT_IMPEDANCE_CONTROL}
STIFFNESS_RTOL = 0.01  # the asked and the LBRServer's stiffness must agree to 1 % on every axis

NATIVE, POSITION_STREAMING, ADMITTANCE = "native", "position_streaming", "admittance"


def fri_name(control_mode: int) -> str:
    return f"{FRI_CONTROL_MODES.get(control_mode, 'unknown')} ({control_mode})"


def stiffness_text(stiffness: CartesianStiffness) -> str:
    t = "/".join(f"{v:g}" for v in stiffness.translational_n_per_m)
    r = "/".join(f"{v:g}" for v in stiffness.rotational_nm_per_rad)
    return f"{t} N/m, {r} N·m/rad"


def same_stiffness(a: CartesianStiffness, b: CartesianStiffness, rtol: float = STIFFNESS_RTOL) -> bool:
    ka = np.array([*a.translational_n_per_m, *a.rotational_nm_per_rad], dtype=float)
    kb = np.array([*b.translational_n_per_m, *b.rotational_nm_per_rad], dtype=float)
    return ka.shape == kb.shape and bool(np.allclose(ka, kb, rtol=rtol, atol=0.0))


@dataclass(frozen=True)
class ServedMode:
    """What a control mode request was mapped to on the session: `how` is NATIVE, POSITION_STREAMING or ADMITTANCE;
    `stiffness` is the spring the arm emulates (ADMITTANCE) or the session's (CARTESIAN_IMPEDANCE_CONTROL)."""

    asked: ControlMode
    session: int
    how: str
    stiffness: CartesianStiffness | None = None

    @property
    def admittance(self) -> bool:
        return self.how == ADMITTANCE

    def line(self) -> str:
        """One line for the log and the recorder: the request, the session, and how it is served."""
        head = f"{self.asked.value} on FRI {fri_name(self.session)}: "
        if self.how == NATIVE:
            spring = f" (LBRServer stiffness {stiffness_text(self.stiffness)})" if self.stiffness else ""
            return head + "the session's own mode" + spring
        if self.how == ADMITTANCE:
            series = (", in series with the session's joint impedance (softer than asked)"
                      if self.session == JOINT_IMPEDANCE_CONTROL else "")
            return (head + f"host admittance streaming joint positions, spring {stiffness_text(self.stiffness)} "
                    f"from the estimated wrench{series}")
        spring = {POSITION_CONTROL: "stiff, no compliance",
                  JOINT_IMPEDANCE_CONTROL: "into the session's joint impedance (the LBRServer's joint stiffness)",
                  CARTESIAN_IMPEDANCE_CONTROL: "into the session's Cartesian impedance"
                                               + (f" ({stiffness_text(self.stiffness)})" if self.stiffness else "")}
        return head + "joint positions streamed, " + spring[self.session]


def serve(asked: ControlMode, stiffness: CartesianStiffness | None, session: int,
          session_stiffness: CartesianStiffness | None, stiffness_source: str) -> ServedMode:
    """How `asked` (with `stiffness`) is served on a session in FRI control mode `session`; ControlModeError where
    it cannot be served safely. `session_stiffness` is the LBRServer's Cartesian stiffness as the cell file states
    it (`stiffness_source`: "<file>: robot.cartesian_stiffness"), None where it states none."""
    asked = ControlMode(asked)
    if session not in (POSITION_CONTROL, CARTESIAN_IMPEDANCE_CONTROL, JOINT_IMPEDANCE_CONTROL):
        raise ControlModeError(f"{asked.value} cannot be served: the FRI session runs {fri_name(session)}, which "
                               "takes no commands; restart LBRServer with POSITION_CONTROL, JOINT_IMPEDANCE_CONTROL "
                               "or CARTESIAN_IMPEDANCE_CONTROL", fri_name(session))
    if asked is ControlMode.CARTESIAN_IMPEDANCE and session == CARTESIAN_IMPEDANCE_CONTROL:
        _check_session_stiffness(stiffness, session_stiffness, stiffness_source)
        return ServedMode(asked, session, NATIVE, session_stiffness)
    if FRI_CONTROL_MODE_OF[asked] == session:
        return ServedMode(asked, session, NATIVE)
    if asked is ControlMode.CARTESIAN_IMPEDANCE:
        spring = stiffness or CartesianStiffness()
        try:
            stiffness_diagonal(spring)
        except ValueError as exc:
            raise ControlModeError(f"cartesian_impedance cannot be emulated on FRI {fri_name(session)}: {exc}",
                                   "bad stiffness") from None
        return ServedMode(asked, session, ADMITTANCE, spring)
    return ServedMode(asked, session, POSITION_STREAMING,
                      session_stiffness if session == CARTESIAN_IMPEDANCE_CONTROL else None)


def cartesian_spring_of(session: int) -> CartesianSpring:
    """Whose spring a Cartesian impedance request gets on a session in FRI control mode `session` (the table's last
    row): the controller's on CARTESIAN_IMPEDANCE_CONTROL, else the host admittance's, made from the wrench estimate."""
    return CartesianSpring.CONTROLLER if session == CARTESIAN_IMPEDANCE_CONTROL else CartesianSpring.WRENCH_ESTIMATE


def _check_session_stiffness(stiffness: CartesianStiffness | None, session_stiffness: CartesianStiffness | None,
                             stiffness_source: str) -> None:
    if stiffness is None:
        return  # the trial takes the session's spring, whatever it is
    if session_stiffness is None:
        raise ControlModeError(
            f"cartesian_impedance with stiffness {stiffness_text(stiffness)} asked on FRI CARTESIAN_IMPEDANCE_CONTROL "
            f"(1), but {stiffness_source} is not set: state the stiffness the LBRServer app runs (FRI does not "
            "report it) so that it can be checked", "stiffness unknown")
    if not same_stiffness(stiffness, session_stiffness):
        raise ControlModeError(
            f"cartesian_impedance with stiffness {stiffness_text(stiffness)} asked, but {stiffness_source} = "
            f"{stiffness_text(session_stiffness)} (the LBRServer's, which FRI cannot change): restart LBRServer with "
            f"the asked stiffness and update the cell file, or ask for the session's (wipe.cartesian_stiffness_n_per_m"
            f", wipe.rotational_stiffness_nm_per_rad)", "stiffness mismatch")
