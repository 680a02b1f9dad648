"""The simulated iiwa behind the Arm interface.

Control as on the robot: joint impedance with gravity compensation (MuJoCo's affine actuators with
`actuatorgravcomp`, so the joint torque sensors read the gravity torques as an iiwa's do), Cartesian set-points
mapped to joints by differential IK at the control rate, and a Cartesian impedance mode for contact work in
which a torque law runs every physics step. Force sensing as on the robot: noisy joint torque sensors, a
momentum observer for the external torques, their 10 Hz low-pass, and the wrench through the damped
pseudo-inverse of Jᵀ as `force.profile`'s stack computes it (sim/force_estimate.py).

Poses at the interface are the arm's own (sim/reality.py): `tool_pose` reports `D @ true` and a set-point X
takes the tool truly to `D⁻¹ X`, D the reality profile's kinematic error (the identity when it is ideal). The
physics, `solve_ik` and the ground-truth methods work on the true poses. The wrench, in the tcp frame, is left
as the true kinematics give it (the error's rotation, a tenth of a degree, turns it by as little).

Ground truth of the pad's contact (scoring only): at every physics step the arm records the pad-plate normal
force (N), the sum over the contacts MuJoCo reports between the pad's contact geoms (the sprung tufts of
assets/ezgripper/ezgripper.xml, every colliding geom under `wiper_pad_body`) and `plate_face`;
`drain_true_pad_forces` hands the steps recorded since its last call to the truth (sim/backend.py).
"""

from __future__ import annotations

from collections import deque
from itertools import repeat

import mujoco
import numpy as np

from wiper_sim.geometry import cross3, identity4
from wiper_sim.config.force_profiles import resolve_force
from wiper_sim.robot.interfaces import TCP_NAMES, CartesianSpring, CartesianStiffness, ControlMode
from wiper_sim.sim.force_estimate import StackWrench
from wiper_sim.sim.ik import DifferentialIK
from wiper_sim.sim import native_steps
from wiper_sim.sim.contact_kernels import pad_plate_contacts, tool_contact_wrench
from wiper_sim.sim.indexing import as_slice
from wiper_sim.sim.reality import reality_of
from wiper_sim.sim.step_kernels import impedance_torque_into, joint_command_into, observe_step
from wiper_sim.sim.world import SimWorld

ARM_JOINTS = [f"iiwa_joint_{i}" for i in range(1, 8)]
ARM_ACTUATORS = [f"iiwa_act_{i}" for i in range(1, 8)]
ARM_TORQUE_SENSORS = [f"iiwa_torque_{i}" for i in range(1, 8)]
TCP_SITES = {"flange": "flange", "nozzle": "nozzle", "camera": "camera_site", "wiper": "wiper"}
# A reaching posture with the tool level, pointing along world +x at the stage (refined by IK at start).
READY_QPOS = np.array([0.0, 0.40, 0.0, -1.81, 0.0, -0.64, -1.57])
VELOCITY_LIMITS_DEG_S = np.array([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])


PAD_BODY = "wiper_pad_body"
PLATE_GEOM = "plate_face"
TRUE_FORCE_STEPS_KEPT = 2_000_000  # undrained per-step truth older than this many steps is dropped (~67 min)


class SimArmError(RuntimeError):
    pass


def pad_contact_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the pad's contact geoms: the colliding geoms of `wiper_pad_body`'s subtree (the tufts)."""
    root = model.body(PAD_BODY).id
    out = []
    for g in range(model.ngeom):
        if not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        body = model.geom_bodyid[g]
        while body > 0 and body != root:
            body = model.body_parentid[body]
        if body == root:
            out.append(g)
    return np.array(out, dtype=int)


SOLVE_DAMPING = 1e-6  # λ of the impedance law's null-space projector, (J Jᵀ + λ I)⁻¹
_ZERO7 = np.zeros(7)  # no noise, no kv·dt term: read by the compiled sensing, never written
_NO_CONTACTS = (np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros(0))
for _array in _NO_CONTACTS:
    _array.flags.writeable = False  # shared by every reader: no contact this step


class PadContacts:
    """The pad-plate contacts MuJoCo reports at the current step, read once per step for all who ask.

    `read()` returns (pad geom id (K,), position world m (K, 3), normal force N (K,)), in one compiled call on
    data.contact (sim/contact_kernels.py); the normal force is read from the constraint forces as mj_contactForce
    does (a pyramidal cone's normal force is the sum of its 2(condim - 1) edge forces; an elliptic one's first row).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData):
        self.model, self.data = model, data
        self.pad_geoms = pad_contact_geoms(model)
        self.plate_geom = model.geom(PLATE_GEOM).id
        # Per (geom1, geom2) of a contact: which of its two geoms is the pad's (0 or 1) when the other is the plate's
        # face, else -1: one lookup per step picks the pad-plate contacts and their pad side.
        self._pad_side = np.full((model.ngeom, model.ngeom), -1, dtype=np.int8)
        self._pad_side[self.pad_geoms, self.plate_geom] = 0
        self._pad_side[self.plate_geom, self.pad_geoms] = 1
        self._pyramidal = model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
        self._stamp: tuple | None = None
        self._last = (np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros(0))

    @classmethod
    def of(cls, world: SimWorld) -> "PadContacts":
        """The world's one reader (made on first use)."""
        reader = getattr(world, "_pad_contacts", None)
        if reader is None or reader.data is not world.data:
            reader = cls(world.model, world.data)
            world._pad_contacts = reader
        return reader

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        data = self.data
        stamp = (data.time, data.ncon, data.nefc)
        if stamp == self._stamp:
            return self._last
        self._stamp = stamp
        if data.ncon == 0:
            self._last = _NO_CONTACTS
            return _NO_CONTACTS
        con = data.contact  # the bindings' views into the contact structs (compiled read: sim/contact_kernels.py)
        found = pad_plate_contacts(con.geom, con.pos, con.efc_address, con.dim, data.efc_force, self._pad_side,
                                   self._pyramidal)
        self._last = found if found[0].size else _NO_CONTACTS
        return self._last


class SimArm:
    """Implements robot.interfaces.Arm on a SimWorld."""

    cartesian_spring = CartesianSpring.CONTROLLER  # the impedance law acts in the physics (force calibration valid)

    def __init__(self, world: SimWorld, qpos: np.ndarray | None = None):
        self.world = world
        model = world.model
        self.joint_ids = np.array([model.joint(n).id for n in ARM_JOINTS])
        self.qpos_adr = model.jnt_qposadr[self.joint_ids]
        self.dof_adr = model.jnt_dofadr[self.joint_ids]
        self.act_ids = np.array([model.actuator(n).id for n in ARM_ACTUATORS])
        self.torque_adr = np.array([model.sensor_adr[model.sensor(n).id] for n in ARM_TORQUE_SENSORS])
        self.site_ids = {tcp: model.site(site).id for tcp, site in TCP_SITES.items()}
        self.pose_error = reality_of(world).arm  # reported = D @ true (identity when ideal)
        self.velocity_limits = np.deg2rad(VELOCITY_LIMITS_DEG_S)
        self._implicit = model.opt.integrator in (mujoco.mjtIntegrator.mjINT_IMPLICIT,
                                                  mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
        self.joint_damping = model.dof_damping[self.dof_adr].copy()
        self._neg_damping = -self.joint_damping  # the passive torque is −D q̇ (made once: sensed every step)
        physics = world.scenario.physics
        self.joint_kp = np.full(7, physics.joint_stiffness_nm_per_rad)
        self.ik = DifferentialIK(model, self.joint_ids, self.velocity_limits, rest_qpos=READY_QPOS)
        self.mode = ControlMode.JOINT_IMPEDANCE
        self.stiffness = CartesianStiffness()
        self._cart_target: tuple[np.ndarray, int] | None = None
        force = resolve_force(world.scenario.force)  # a Scenario built without load_scenario has it unset
        # Two first-order stages at the published cut-off: the momentum observer itself (gain 2π f_c), then the
        # low-pass on the external joint torques, as lbr_fri's; robot/force.py's MomentumObserver and WrenchFilter,
        # compiled into one call a step (sim/step_kernels.observe_step).
        self.lowpass_hz = force.lowpass_hz
        self.observer_gain_per_s = 2.0 * np.pi * force.lowpass_hz
        self._sensing = np.zeros((5, 7))  # residual, integral, p0, filtered τ_ext, started flags
        self._sensed_mass_prev = np.zeros((7, 7))
        self.torque_noise = force.torque_noise_nm
        self.estimate = StackWrench(self, force)  # the profile's damping, deadband and point
        self.tau_ext = np.zeros(7)
        self._mass = np.zeros((model.nv, model.nv))
        # The arm's rows of qpos, qvel, the actuators and the torque sensors: slices where they are contiguous
        # (the cell's arm comes first, so they are), which index without the fancy-index copy every step asks.
        self._dofs = as_slice(self.dof_adr)
        self._qpos_rows = as_slice(self.qpos_adr)
        self._act_rows = as_slice(self.act_ids)
        self._torque_rows = as_slice(self.torque_adr)
        if not all(isinstance(rows, slice) for rows in (self._dofs, self._qpos_rows, self._act_rows,
                                                           self._torque_rows)):
            raise SimArmError("the arm's qpos, dof, actuator and torque-sensor rows must each be consecutive in the "
                              "model (the compiled per-step code reads them as blocks): "
                              f"dofs {self.dof_adr.tolist()}, actuators {self.act_ids.tolist()}")
        self._dof0, self._qpos0 = self._dofs.start, self._qpos_rows.start
        self._act0, self._torque0 = self._act_rows.start, self._torque_rows.start
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._set_joint_impedance_gains()
        start = READY_QPOS if qpos is None else np.asarray(qpos, dtype=float)
        self.reset_to(start)
        # Ground truth: the pad-plate normal force at every physics step (time s, force N).
        self.pad_contacts = PadContacts.of(world)
        self._true_pad_steps: deque = deque(maxlen=TRUE_FORCE_STEPS_KEPT)
        self._lowpass_alpha(model.opt.timestep)
        self._step_views: tuple = (None,)  # (data, its qvel, sensordata, qacc, qfrc_bias), bound at the first step
        # The momentum observer integrates the joint torques at every physics step (as the robot's controller
        # does at its own rate): per control tick the actuator torque changes too much within the tick.
        # The same sensing from compiled code for the steps in which nothing touches (sim/native_steps.py).
        self._native_fields = self._native_data_fields()
        self._native_bound: tuple = (None,)  # (data, the runner's arguments that stay while data does)
        self._no_noise = np.zeros((world.steps_per_tick, 7))  # the runner's noise rows when the sensors have none
        world.add_step_hook("arm", self._after_step, contact_free=self._contact_free_steps,
                            native=self._native_sensed_steps if self._native_fields is not None else None)

    # ------------------------------------------------------------------ set-up
    def _set_joint_impedance_gains(self) -> None:
        model = self.world.model
        inertia_guess = np.array([2.0, 2.0, 0.6, 0.6, 0.15, 0.1, 0.05])  # joint-space inertia at reach (kg m²)
        kv = 2.0 * self.world.scenario.physics.joint_damping_ratio * np.sqrt(self.joint_kp * inertia_guess)
        self.joint_kv = kv
        for i, act in enumerate(self.act_ids):
            model.actuator_gaintype[act] = mujoco.mjtGain.mjGAIN_FIXED
            model.actuator_biastype[act] = mujoco.mjtBias.mjBIAS_AFFINE
            model.actuator_gainprm[act, 0] = self.joint_kp[i]
            model.actuator_biasprm[act, :3] = [0.0, -self.joint_kp[i], -kv[i]]
            model.actuator_ctrllimited[act] = 0
        self._keep_kv()

    def _set_torque_mode(self) -> None:
        model = self.world.model
        for act in self.act_ids:
            model.actuator_gainprm[act, 0] = 1.0
            model.actuator_biasprm[act, :3] = 0.0
        self._keep_kv()

    def _keep_kv(self) -> None:
        """Keep the sensing's kv·dt (the actuators' velocity gains as just set, 0 in torque mode, N·m·s/rad, times the
        timestep s; zeros for an explicit integrator), which it reads every physics step."""
        kv = -self.world.model.actuator_biasprm[self.act_ids, 2]
        self._sense_kv_dt = kv * self.world.model.opt.timestep if self._implicit else np.zeros(7)

    def reset_to(self, qpos: np.ndarray) -> None:
        data = self.world.data
        data.qpos[self.qpos_adr] = qpos
        data.qvel[self.dof_adr] = 0.0
        data.ctrl[self.act_ids] = qpos
        self.q_set = np.array(qpos, dtype=float)
        self._qd_set = np.zeros(7)
        mujoco.mj_forward(self.world.model, data)
        mujoco.mj_fullM(self.world.model, data, self._mass)
        self._sensing[:] = 0.0
        self.tau_ext = np.zeros(7)
        self._noise_block = (np.zeros((0, 7)), 0)  # the tick's sensor noise, drawn at its first step (none yet)

    def solve_ik(self, world_T_tcp: np.ndarray, tcp: str = "flange", q_init: np.ndarray | None = None) -> np.ndarray:
        """Joint angles that put `tcp` truly at `world_T_tcp` (the twin's frame, not the arm's reported one)."""
        q, err = self.ik.solve(self.q_set if q_init is None else q_init, world_T_tcp, self._site(tcp))
        if err > 1e-3:
            raise SimArmError(f"no IK solution for tcp {tcp!r} at {np.round(world_T_tcp[:3, 3], 4)} m "
                              f"(residual {err * 1000:.1f} mm): outside the iiwa's reach or limits")
        return q

    # ------------------------------------------------------------------ Arm interface
    def _site(self, tcp: str) -> int:
        if tcp not in self.site_ids:
            raise ValueError(f"tcp = {tcp!r}: allowed: {', '.join(TCP_NAMES)}")
        return self.site_ids[tcp]

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        """The reported `world_T_tcp`: the true pose through the arm's kinematic error."""
        return self.pose_error.reported(self.tool_pose_site(self._site(tcp)))

    def joint_positions(self) -> np.ndarray:
        return self.world.data.qpos[self.qpos_adr].copy()

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        site = self._site(tcp)
        world_T_tcp = self.pose_error.to_true(world_T_tcp)  # the set-point is in the arm's frame
        ticks = max(1, int(round(duration_s / self.world.control_dt)))
        if self.mode == ControlMode.CARTESIAN_IMPEDANCE:
            self._cart_target = (np.array(world_T_tcp, dtype=float), site)
            for _ in range(ticks):
                self.world.tick()
            return
        dt = self.world.control_dt
        for _ in range(ticks):
            self._command_joints(self.ik.step(self.q_set, world_T_tcp, site, dt), dt)

    def servo_joints(self, q_rad: np.ndarray, duration_s: float) -> None:
        """Command one joint set-point (rad, A1..A7) in joint impedance and hold it for `duration_s` (at least one
        control tick): the building block of a point-to-point move (robot.motion.JointLine)."""
        if self.mode == ControlMode.CARTESIAN_IMPEDANCE:
            raise SimArmError("servo_joints needs joint impedance: the arm is in Cartesian impedance")
        q_rad = np.array(q_rad, dtype=float)
        if q_rad.shape != (7,) or not np.all(np.isfinite(q_rad)):
            raise SimArmError(f"servo_joints: {q_rad.tolist()} is not 7 finite joint angles (rad)")
        dt = self.world.control_dt
        for _ in range(max(1, int(round(duration_s / dt)))):
            self._command_joints(q_rad, dt)

    def _command_joints(self, q_set: np.ndarray, dt: float) -> None:
        """One control tick toward the joint set-point `q_set` (rad)."""
        q_prev = self.q_set
        self.q_set = q_set
        # Feed-forward through the position input, so that τ = kp(q_d - q) + kv(q̇_d - q̇) + M q̈_d (M of the last
        # sensed step), compiled: sim/step_kernels.joint_command_into.
        self._qd_set = joint_command_into(self.world.data.ctrl, self._act0, q_set, q_prev, self._qd_set,
                                          dt, self.joint_kv, self.joint_kp, self._mass, self._dof0)
        self.world.tick()

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> None:
        mode = ControlMode(mode)
        if mode == ControlMode.CARTESIAN_IMPEDANCE:
            self.stiffness = stiffness or CartesianStiffness()
            kt = np.asarray(self.stiffness.translational_n_per_m)
            kr = np.asarray(self.stiffness.rotational_nm_per_rad)
            if np.any(kt > 5000.0) or np.any(kr > 300.0) or not 0.1 <= self.stiffness.damping_ratio <= 1.0:
                raise SimArmError(f"Cartesian stiffness {self.stiffness}: the iiwa allows translational <= 5000 N/m, "
                                  "rotational <= 300 N·m/rad and damping 0.1-1")
            self._cart_target = (self.tool_pose_site(self.site_ids["flange"]), self.site_ids["flange"])
            self._set_torque_mode()
            self.world.step_torque_law = self._cartesian_impedance_torque
        else:
            if self.mode == ControlMode.CARTESIAN_IMPEDANCE:
                self.restart_joint_set_point()
            self.world.step_torque_law = None
            self._set_joint_impedance_gains()
        self.mode = mode

    def restart_joint_set_point(self) -> None:
        """The joint set-point restarts where the arm is, at rest: the next joint tick's feed-forward differentiates
        from here, not from a set-point stream that ended before (a Cartesian phase, a replay's mode switch)."""
        self.q_set = self.joint_positions()
        self._qd_set = np.zeros(7)
        self.world.data.ctrl[self.act_ids] = self.q_set

    def stop(self) -> None:
        if self.mode == ControlMode.CARTESIAN_IMPEDANCE:
            self._cart_target = (self.tool_pose_site(self.site_ids["flange"]), self.site_ids["flange"])
        else:
            self.restart_joint_set_point()

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        """External wrench on the tool from the joint torques, in the tcp frame: (f N, torque N·m about tcp)."""
        return self.estimate.at_tcp(self._site(tcp), self.tau_ext)

    # ------------------------------------------------------------------ internals
    def _site_jacobian(self, site: int) -> np.ndarray:
        mujoco.mj_jacSite(self.world.model, self.world.data, self._jacp, self._jacr, site)
        # Column-major on purpose (as np.vstack of the index-array reads laid it out): BLAS sums the products of a
        # column-major and a row-major Jacobian in different orders (the last bits of a trial).
        jac = np.empty((6, 7), order="F")
        jac[:3] = self._jacp[:, self.dof_adr]
        jac[3:] = self._jacr[:, self.dof_adr]
        return jac

    def _after_step(self, world: SimWorld, dt: float) -> None:
        """After every physics step: the arm's torque sensing (the robot's), then the pad's true normal force (the
        twin's, for scoring). One hook for both: it runs 500 times a simulated second.

        A torque sensor reads data.sensordata's joint torque plus its noise (N·m), less kv·dt·q̈ in joint
        impedance: MuJoCo's implicit integrator applies the velocity-dependent part of the actuator force at the
        step's new velocity, while the sensor is evaluated at the old one, so the torque a joint really transmitted
        over the step is the sensor's value less kv·dt·q̈. Without this, fast motions read tens of N of phantom
        force. (In Cartesian impedance the actuators are torque sources, kv = 0: the sensor's value.) The momentum
        observer and the low-pass follow in one compiled call (sim/step_kernels.observe_step)."""
        data = world.data
        views = self._step_views
        if views[0] is not data:  # MjData hands out a new array object per attribute read: the views kept
            views = self._step_views = (data, data.qvel, data.sensordata, data.qacc, data.qfrc_bias)
        mujoco.mj_fullM(world.model, data, self._mass)
        noise = _ZERO7
        if self.torque_noise > 0.0:
            block, used = self._tick_noise(world)
            self._noise_block = (block, used + 1)
            noise = block[used]
        alpha = self._lowpass_alpha_at[1] if dt == self._lowpass_alpha_at[0] else self._lowpass_alpha(dt)
        # qvel is the step's new velocity: the joint damping acted at it under the implicit integrator.
        self.tau_ext = observe_step(self._sensing, self._sensed_mass_prev, self._mass, self._dof0, views[1], views[2],
                                    self._torque0, views[3], self._sense_kv_dt, noise, views[4], self._neg_damping, dt,
                                    self.observer_gain_per_s, alpha)
        self._true_pad_steps.append((data.time, self.true_pad_force() if data.ncon else 0.0))

    def _native_data_fields(self) -> native_steps.DataFields | None:
        """The world's mjData fields the native steps read, or None where that path cannot run here."""
        if native_steps.callbacks_installed() or not native_steps.available()[0]:
            return None
        try:
            return native_steps.DataFields(self.world.data)
        except native_steps.NativeUnavailable:  # the probed offsets do not read this data's fields: the bindings
            return None

    def _native_sensed_steps(self, n: int, times: np.ndarray) -> int:
        """Up to n physics steps with this hook's sensing, natively (the world's NativeSteps): the same calls, in
        the same order, with the same noise draws as _after_step's. Returns the steps run (0: none here)."""
        world, data = self.world, self.world.data
        if data.ncon or not native_steps.memory_headroom(data):  # sim/native_steps.py: when it may run
            return 0
        bound = self._native_bound
        if bound[0] is not data:
            fields = self._native_fields
            if fields.data is not data:
                return 0
            bound = self._native_bound = (data, (world.model._address, data._address, fields.ncon, fields.time,
                                                 self._mass, self._sensing, self._sensed_mass_prev, self._dof0,
                                                 data.qvel, data.sensordata, self._torque0, data.qacc,
                                                 data.qfrc_bias, self._neg_damping))
        dt = world.model.opt.timestep
        noisy = self.torque_noise > 0.0
        if noisy:
            block, used = self._tick_noise(world)  # drawn before the first step: no other draw falls between
            rows = block[used:]
        else:
            rows = self._no_noise
        if len(rows) < n:  # a tick begun by steps taken elsewhere: the per-step path keeps the stream's order
            return 0
        alpha = self._lowpass_alpha_at[1] if dt == self._lowpass_alpha_at[0] else self._lowpass_alpha(dt)
        done = native_steps.sensed_steps(*bound[1], n, times, self._sense_kv_dt, rows, dt, self.observer_gain_per_s,
                                         alpha)
        sensed = done - 1 if data.ncon else done
        if noisy:
            self._noise_block = (block, used + sensed)
        if sensed:
            self.tau_ext = self._sensing[3].copy()
        return done

    def _tick_noise(self, world: SimWorld) -> tuple[np.ndarray, int]:
        """The tick's sensor noise (steps_per_tick, 7) N·m and the rows of it used. A tick's noise is drawn at its
        first step, in one call: the values seven at a time would give, at the same place in the world generator's
        stream (no other draw falls between a tick's steps)."""
        block, used = self._noise_block
        if used == len(block):
            block, used = world.rng.normal(0.0, self.torque_noise, (world.steps_per_tick, 7)), 0
            self._noise_block = (block, used)
        return block, used

    def _contact_free_steps(self, world: SimWorld, times: np.ndarray) -> None:
        """_after_step's record for steps without contacts (the sensing itself ran natively): no pad force."""
        self._true_pad_steps.extend(zip(times.tolist(), repeat(0.0)))

    def _lowpass_alpha(self, dt: float) -> float:
        """The low-pass's step gain for a step of dt s (WrenchFilter's), kept for the last dt."""
        alpha = 1.0 - np.exp(-2.0 * np.pi * self.lowpass_hz * dt)
        self._lowpass_alpha_at = (dt, alpha)
        return alpha

    def _cartesian_impedance_torque(self) -> None:
        """τ = Jᵀ (K e − D ẋ) + null-space posture; gravity compensation comes through the actuators. MuJoCo's
        Jacobian, the law compiled (sim/step_kernels.impedance_torque_into), into the arm's actuator rows."""
        target, site = self._cart_target
        model, data = self.world.model, self.world.data
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, site)
        k, d, lower, upper = self._impedance_gains()
        impedance_torque_into(data.ctrl, self._act0, data.site_xpos[site], data.site_xmat[site], target, self._jacp,
                              self._jacr, self._dof0, data.qvel, data.qpos, self._qpos0, k, d, lower, upper,
                              READY_QPOS, SOLVE_DAMPING)

    def _impedance_gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The law's stiffness k, damping d (6,) and the actuators' torque limits, lower and upper (7,), kept while
        the stiffness and the limits are the ones they were made from (the law runs every physics step)."""
        stiffness = self.stiffness
        limits = self.world.model.actuator_forcerange[self._act_rows, 1]
        cached = getattr(self, "_gains", None)
        if cached is None or cached[0] is not stiffness or not np.array_equal(cached[3], limits):
            k = np.concatenate([stiffness.translational_n_per_m, stiffness.rotational_nm_per_rad])
            # Damping from the stiffness and an effective Cartesian mass of a few kg (rotational inertia ~0.05).
            mass = np.array([3.0, 3.0, 3.0, 0.05, 0.05, 0.05])
            d = 2.0 * stiffness.damping_ratio * np.sqrt(k * mass)
            limits = limits.copy()
            cached = self._gains = (stiffness, k, d, limits, -limits)
        return cached[1], cached[2], cached[4], cached[3]

    def tool_pose_site(self, site: int) -> np.ndarray:
        """The true pose of a site (ground truth and the controller's own use)."""
        data = self.world.data
        pose = identity4()
        pose[:3, :3] = data.site_xmat[site].reshape(3, 3)
        pose[:3, 3] = data.site_xpos[site]
        return pose

    # ------------------------------------------------------------------ ground truth (scoring and tests only)
    def true_contact_wrench(self, tcp: str = "wiper") -> np.ndarray:
        """Sum of contact forces on the gripper's geoms, in the tcp frame (N, N·m about the tcp)."""
        model, data = self.world.model, self.world.data
        site = self._site(tcp)
        origin = data.site_xpos[site]
        rotation = data.site_xmat[site].reshape(3, 3)
        ncon = data.ncon
        on_tool = self._tool_geoms()
        contacts = data.contact
        geoms = contacts.geom[:ncon]
        first_on_tool = on_tool[geoms[:, 0]]
        # Contacts between the tool and the rest, in MuJoCo's order (the sums as a loop over all of them adds).
        picked = np.flatnonzero(first_on_tool != on_tool[geoms[:, 1]])
        if native_steps.library_loaded():  # the loop below from compiled code (sim/contact_kernels.py)
            total = tool_contact_wrench(model._address, data._address, picked, first_on_tool[picked], contacts.frame,
                                        contacts.pos, origin)
        else:
            total = self._tool_contact_sum(picked, first_on_tool, origin)
        return np.concatenate([rotation.T @ total[:3], rotation.T @ total[3:]])

    def _tool_contact_sum(self, picked: np.ndarray, first_on_tool: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """The force on the tool (world, N) and its moment about `origin` (N·m), (6,), summed over the contacts
        `picked` through the bindings' mj_contactForce."""
        model, data = self.world.model, self.world.data
        contacts = data.contact
        total = np.zeros(6)
        buf = np.zeros(6)
        for i in picked:
            mujoco.mj_contactForce(model, data, int(i), buf)
            frame = contacts.frame[i].reshape(3, 3)
            # mj_contactForce gives the force geom1 exerts on geom2, in the contact frame.
            force_world = frame.T @ buf[:3]
            if first_on_tool[i]:
                force_world = -force_world
            arm = contacts.pos[i] - origin
            total[:3] += force_world
            total[3:] += cross3(arm, force_world)
        return total

    def _tool_geoms(self) -> np.ndarray:
        """Per geom: whether it belongs to the gripper's subtree (made once)."""
        if getattr(self, "_on_tool", None) is None:
            model = self.world.model
            root = model.body("ezgripper").id
            self._on_tool = np.array([self._in_subtree(int(model.geom_bodyid[g]), root) for g in range(model.ngeom)],
                                     dtype=bool)
        return self._on_tool

    def true_pad_force(self) -> float:
        """The pad-plate normal force now (N): the sum over MuJoCo's contacts of the pad's tufts with the plate."""
        force = self.pad_contacts.read()[2]
        return float(force.sum()) if force.size else 0.0  # (an empty sum is 0.0 too, at a few µs every step)

    def drain_true_pad_forces(self) -> np.ndarray:
        """(N, 2): (time s, pad-plate normal force N) at each physics step since the last call, oldest first."""
        steps = np.array(self._true_pad_steps, dtype=float).reshape(-1, 2)
        self._true_pad_steps.clear()
        return steps

    def _in_subtree(self, body: int, root: int) -> bool:
        model = self.world.model
        while body > 0:
            if body == root:
                return True
            body = model.body_parentid[body]
        return False

    def wrist_sensor_wrench(self, tcp: str = "wiper") -> np.ndarray:
        """The wrist F/T sensor (ground truth), tared for the gripper's weight, as the force on the tool in the
        tcp frame."""
        model, data = self.world.model, self.world.data
        force_adr = model.sensor_adr[model.sensor("wrist_force").id]
        site_ft = model.site("ft_site").id
        r_ft = data.site_xmat[site_ft].reshape(3, 3)
        reading_world = r_ft @ data.sensordata[force_adr:force_adr + 3]
        root = model.body("ezgripper").id
        weight_world = model.body_subtreemass[root] * model.opt.gravity
        # The sensor reads what the flange side exerts on the gripper: −(external + weight) at rest.
        external_world = -reading_world - weight_world
        rotation = data.site_xmat[self._site(tcp)].reshape(3, 3)
        return rotation.T @ external_world
