"""Thin PyBullet wrapper: one client per instance, the arm loaded as a pure torque plant.

Everything PyBullet adds beyond the rigid-body equations of the paper is switched off
here, once, so that a step is exactly semi-implicit Euler on ``W q̈ + Q q̇ + g = τ``:
the default velocity motors (they brake every joint), the default link damping of 0.04,
inertia recomputed from collision shapes, joint velocity caps. Loading, the kept URDF
files, the lots of arms per multibody and the pool of idle worlds are
``fara_gym.bullet_pool``'s.
"""

from __future__ import annotations

import os
from collections import deque
from itertools import chain, repeat
from operator import itemgetter

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from fara_gym import bullet_pool as pool
from fara_gym.bullet_pool import ARM_SPACING, ARMS_PER_BODY, drain_idle, idle_clients  # noqa: F401
from fara_gym.model import GRAVITY, N_JOINTS, ArmParameters


def _check_display() -> None:
    """Raise ``RuntimeError`` unless an X server answers at ``$DISPLAY`` (opened and
    closed again with Xlib, as PyBullet's GUI would; an unreachable one makes PyBullet
    call exit() and take the interpreter down)."""
    import ctypes
    import ctypes.util

    display = os.environ.get("DISPLAY")
    hint = ("use render_mode='rgb_array' for headless frames (Gymnasium's check_env: pass "
            "skip_render_check=True, or run under xvfb-run)")
    if not display:
        raise RuntimeError(f"render_mode='human' needs a display (DISPLAY is not set); {hint}")
    lib = ctypes.util.find_library("X11")
    if lib is None:
        raise RuntimeError(f"render_mode='human' needs libX11, which is not installed; {hint}")
    x11 = ctypes.CDLL(lib)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        raise RuntimeError(f"render_mode='human': cannot open the display DISPLAY={display!r}; {hint}")
    x11.XCloseDisplay(handle)


_TORQUE = pb.TORQUE_CONTROL
_UNUSED = (0.0,) * N_JOINTS  # setJointMotorControlArray's slots torque control ignores
_Q, _QD = itemgetter(0), itemgetter(1)  # q, q̇ of one joint's getJointStates entry


def _write_states(states, out: NDArray) -> None:
    """Every joint's (q, q̇) from ``states`` (a list of getJointStates results, each a
    tuple of entries (q, q̇, reactions, torque), together the joints of every arm in arm
    order) into ``out`` (n_arms, 6) as (q1, q2, q3, q̇1, q̇2, q̇3) per arm.

    Two ``np.fromiter`` over ``map(itemgetter)``, the positions then the velocities, each
    written into its three columns: the same float64 values as one pass over (q, q̇)
    pairs and a transpose, at a lower cost."""
    n = 3 * out.shape[0]
    out[:, :N_JOINTS] = np.fromiter(map(_Q, chain.from_iterable(states)), np.float64, n).reshape(-1, N_JOINTS)
    out[:, N_JOINTS:] = np.fromiter(map(_QD, chain.from_iterable(states)), np.float64, n).reshape(-1, N_JOINTS)


class BulletWorld:
    """N FARA-AT2 arms in one PyBullet client, stepped together by one ``stepSimulation``.

    A world of several arms holds them as **multibodies of up to ``ARMS_PER_BODY`` arms**
    (``bullet_pool``: each arm a subtree of a fixed root), so a step is one
    ``setJointMotorControlArray`` and one ``getJointStates`` per lot of 31 arms and one
    ``stepSimulation`` (three calls up to 31 arms) instead of two calls per arm. The
    subtrees of a fixed base do not interact, and the arms do not
    touch (collision filtering off, bases ``ARM_SPACING`` apart), so PyBullet integrates
    each exactly as if it were alone (tested bit for bit against lone arms). A world of one
    arm, a world whose arms changed plant (``replace_arm``) and a world of packaged arms with
    no writable temporary folder for its combined file hold one multibody per
    arm (two per-body calls per arm and step): the same numbers, bit for bit.

    Args:
        dt: physics step [s].
        params: one entry per arm: link inertia to load instead of the file's (e.g. with a
            payload), or None for the packaged URDF.
        gui: open a window (``pybullet.GUI``) instead of ``pybullet.DIRECT``.
        one_body_per_arm: hold every arm as its own multibody from the start, the layout
            ``replace_arm`` turns a world into (for measuring and testing that layout).
    """

    def __init__(self, dt: float, params: list[ArmParameters | None], gui: bool = False,
                 one_body_per_arm: bool = False) -> None:
        self.dt = float(dt)
        self.client = -1
        if gui:
            # PyBullet's GUI calls exit() when it finds no X server; fail politely instead.
            _check_display()
        self.joints = list(range(N_JOINTS))
        self.n_arms = len(params)
        self._params = list(params)
        self._arm_keys = [b"" if p is None else pool.params_key(p) for p in params]
        # Worlds forced to one body per arm (measurements of that layout) are not pooled:
        # the pool hands out a world of the usual layout for the same key.
        self._key = None if gui or one_body_per_arm else (repr(self.dt).encode(), *self._arm_keys)
        idle = pool.take_idle(self._key)
        if idle:
            self.client, layout = idle
            self._set_layout(*layout)
            return
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet")
        c = self.client  # a new client starts with an empty world
        try:
            pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=c)
            pb.setTimeStep(self.dt, physicsClientId=c)
            try:
                world = pool.load_world(c, params) if self.n_arms > 1 and not one_body_per_arm else None
            except OSError:
                # No combined file (no usable temporary folder): packaged arms load from
                # the packaged file itself, one multibody per arm (the same numbers).
                if any(p is not None for p in params):
                    raise
                world = None
            if world is not None:
                self._set_layout(None, *world)
            else:
                self._set_layout(self._load_bodies(), None)
        except BaseException:
            # Not close(): a world that failed to load must not be filed in the idle pool.
            pb.disconnect(c)
            self.client = -1
            raise

    def _load_bodies(self, paths: list[str] | None = None) -> list[int]:
        """One multibody per arm, each from its arm's kept URDF file (one per distinct arm
        and process: the packaged file itself for the packaged arm), or from ``paths``."""
        paths = paths or [pool.kept_urdf_file(p) for p in self._params]
        return [pool.load_arm(self.client, path, i) for i, path in enumerate(paths)]

    def _set_layout(self, bodies: list[int] | None, combined: list[int] | None,
                    arm_body: list[int] | None = None, arm_joints: list[list[int]] | None = None) -> None:
        """Either ``bodies`` (one multibody per arm, joints 0–2 each) or ``combined`` (the
        multibodies of lots of arms, arm i in ``arm_body[i]`` with joints ``arm_joints[i]``)."""
        self.bodies, self.combined = bodies, combined
        self.arm_body, self.arm_joints = arm_body, arm_joints
        if combined is not None:
            self.lots = pool.lots(arm_body, arm_joints, combined)

    def _arm(self, i: int) -> tuple[int, list[int]]:
        """Arm ``i``'s (body id, joint indices)."""
        if self.combined is not None:
            return self.arm_body[i], self.arm_joints[i]
        return self.bodies[i], self.joints

    def replace_arm(self, i: int, params: ArmParameters | None) -> None:
        """Make arm ``i`` the arm with ``params``' inertia (None: the packaged URDF), at
        q = q̇ = 0 as after a load; nothing is done if it is that arm already.

        Its body is removed and the new one loaded in its place on the grid (~2 ms, for a
        reset that changes the plant, e.g. a payload drawn per episode). A world held as
        one multibody first becomes one multibody per arm, every other arm's (q, q̇)
        carried over exactly: a multibody cannot change one subtree's inertia, and
        reloading all N arms at every payload change would cost N loads. Each arm is then
        its own multibody with no contacts, so the others' numbers do not change (tested
        bit for bit against lone arms)."""
        key = b"" if params is None else pool.params_key(params)
        if self._arm_keys[i] == key:
            return
        c = self.client
        # Every file before any body is removed: a write that fails (OSError) leaves the
        # world as it was. The same file for the same arm every time: a fresh temporary
        # name per reload grew the client's memory at every payload change
        # (bullet_pool.kept_urdf_file).
        path = pool.kept_urdf_file(params)
        if self.combined is not None:
            paths = [pool.kept_urdf_file(p) for p in self._params]
            states = [BulletWorld.state(self, k) for k in range(self.n_arms)]
            for body in self.combined:
                pb.removeBody(body, physicsClientId=c)
            self._set_layout(self._load_bodies(paths), None)
            for k, (q, qd) in enumerate(states):
                BulletWorld.reset(self, k, q, qd)
        pb.removeBody(self.bodies[i], physicsClientId=c)
        self.bodies[i] = pool.load_arm(c, path, i)
        self._arm_keys[i] = key
        self._params[i] = params
        if self._key is not None:  # the idle pool files the world under its arms' plants
            self._key = (self._key[0], *self._arm_keys)

    def reset(self, i: int, q: NDArray, qd: NDArray) -> None:
        """Set arm ``i``'s joint positions [rad] and velocities [rad/s], each (3,)."""
        body, joints = self._arm(i)
        for k, j in enumerate(joints):
            pb.resetJointState(body, j, float(q[k]), float(qd[k]), physicsClientId=self.client)

    def step(self, tau: NDArray, out: NDArray) -> None:
        """Apply joint torques ``tau`` (n_arms, 3) [N·m] for one step and write every
        arm's new (q, q̇) into ``out`` (n_arms, 6) [rad, rad/s]."""
        c, joints, unused = self.client, self.joints, _UNUSED
        control, get = pb.setJointMotorControlArray, pb.getJointStates
        # Positional arguments only (PyBullet's keyword parsing is a large part of a
        # call). Torque control reads only ``forces``; the target and gain slots before
        # ``physicsClientId`` are parsed and ignored (pybullet.c), so ``unused``.
        if self.combined is not None:  # one call each way per lot of arms
            flat = tau.ravel().tolist()  # one conversion, a list slice per lot
            for body, every, u, entries in self.lots:
                control(body, every, _TORQUE, u, u, flat[entries], u, u, c)
            pb.stepSimulation(c)
            _write_states([get(body, every, c) for body, every, _, _ in self.lots], out)
            return
        if self.n_arms == 1:  # the single env: no loops, no list building
            body = self.bodies[0]
            control(body, joints, _TORQUE, unused, unused, tau[0].tolist(), unused, unused, c)
            pb.stepSimulation(c)
            s0, s1, s2 = get(body, joints, c)
            out[0] = (s0[0], s1[0], s2[0], s0[1], s1[1], s2[1])
            return
        # Every per-arm call through map (C-level loops, no Python bytecode per arm):
        # cheaper than a for loop.
        bodies = self.bodies
        deque(map(control, bodies, repeat(joints), repeat(_TORQUE), repeat(unused),
                  repeat(unused), tau.tolist(), repeat(unused), repeat(unused), repeat(c)), 0)
        pb.stepSimulation(c)
        _write_states(list(map(get, bodies, repeat(joints), repeat(c))), out)

    def state(self, i: int = 0) -> tuple[NDArray, NDArray]:
        """Arm ``i``'s joint positions [rad] and velocities [rad/s], each (3,)."""
        body, joints = self._arm(i)
        states = pb.getJointStates(body, joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def render(self, width: int = 480, height: int = 360) -> NDArray:
        """An RGB frame (height, width, 3) uint8 from the headless tiny renderer."""
        view = pb.computeViewMatrixFromYawPitchRoll([0.0, 0.0, 0.4], 1.8, 45.0, -20.0, 0.0, 2,
                                                     physicsClientId=self.client)
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.05, 10.0,
                                             physicsClientId=self.client)
        _, _, rgba, _, _ = pb.getCameraImage(width, height, view, proj,
                                            renderer=pb.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]

    def close(self) -> None:
        """Release the world: kept idle for the next env with the same arms (arms reset
        to q = q̇ = 0) or disconnected; safe to call more than once."""
        if self.client < 0:
            return
        c = self.client
        if not pb.getConnectionInfo(c)["isConnected"]:
            self.client = -1
            return
        if self._key is not None:
            zeros = np.zeros(N_JOINTS)
            for i in range(self.n_arms):
                BulletWorld.reset(self, i, zeros, zeros)  # BulletArm.reset takes no index
        layout = (self.bodies, self.combined, self.arm_body, self.arm_joints)
        if not pool.keep_idle(self._key, c, layout, self.n_arms):
            pb.disconnect(c)
        self.client = -1

    def _dofs(self, arm: int, values: NDArray) -> tuple[int, list[float], list[int]]:
        """(body, joint-space vector of that body with ``values`` (3,) at arm ``arm``'s
        degrees of freedom and 0 elsewhere, those degrees of freedom's positions)."""
        body, joints = self._arm(arm)
        if self.combined is None:
            return body, np.asarray(values, dtype=np.float64).tolist(), list(range(N_JOINTS))
        # PyBullet numbers a body's degrees of freedom by link.
        order = sorted(j for k, b in enumerate(self.arm_body) if b == body for j in self.arm_joints[k])
        at = [order.index(j) for j in joints]
        full = np.zeros(len(order))
        full[at] = values
        return body, full.tolist(), at

    def mass_matrix(self, q: NDArray, arm: int = 0) -> NDArray:
        """PyBullet's own W(q) (3, 3) of arm ``arm``, for cross-checks."""
        body, full, at = self._dofs(arm, q)
        w = np.array(pb.calculateMassMatrix(body, full, physicsClientId=self.client))
        return w[np.ix_(at, at)]

    def inverse_dynamics(self, q: NDArray, qd: NDArray, qdd: NDArray, arm: int = 0) -> NDArray:
        """PyBullet's own τ = W q̈ + Q q̇ + g (3,) of arm ``arm``, for cross-checks."""
        body, fq, at = self._dofs(arm, q)
        _, fqd, _ = self._dofs(arm, qd)
        _, fqdd, _ = self._dofs(arm, qdd)
        tau = np.array(pb.calculateInverseDynamics(body, fq, fqd, fqdd, physicsClientId=self.client))
        return tau[at]


class BulletArm(BulletWorld):
    """One FARA-AT2 in its own PyBullet client (a world of one arm), with PyBullet's own
    dynamics for cross-checks.

    Args:
        dt: physics step [s].
        gui: open a window (``pybullet.GUI``) instead of ``pybullet.DIRECT``.
        params: link inertia to load instead of the file's (e.g. with a payload), loaded
            from the packaged URDF rewritten once per distinct arm (``bullet_pool.kept_urdf_file``).
    """

    def __init__(self, dt: float, gui: bool = False, params: ArmParameters | None = None) -> None:
        super().__init__(dt, [params], gui=gui)
        self.body = self.bodies[0]
        self._out = np.empty((1, 6))

    def reset(self, q: NDArray, qd: NDArray) -> None:  # type: ignore[override]
        """Set joint positions [rad] and velocities [rad/s], each (3,)."""
        super().reset(0, q, qd)

    def step(self, tau: NDArray) -> None:  # type: ignore[override]
        """Apply joint torques (3,) [N·m] for one step; PyBullet forgets them afterwards."""
        super().step(np.asarray(tau, dtype=np.float64)[None], self._out)


