"""Thin PyBullet wrapper: one client per instance, the arm loaded as a pure torque plant.

Everything PyBullet adds beyond the rigid-body equations of the paper is switched off
here, once, so that a step is exactly semi-implicit Euler on ``W q̈ + Q q̇ + g = τ``:
the default velocity motors (they brake every joint), the default link damping of 0.04,
inertia recomputed from collision shapes, joint velocity caps.
"""

from __future__ import annotations

import os
import re
import tempfile

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from fara_gym.assets import URDF_PATH
from fara_gym.model import GRAVITY, N_JOINTS, ArmParameters


def _urdf_with_inertia(params: ArmParameters) -> str:
    """The packaged URDF text with the three actuated links' <inertial> blocks replaced."""
    text = URDF_PATH.read_text()
    body = text.index("<robot")  # the header comment mentions <inertial> too
    blocks = list(re.finditer(r"<inertial>.*?</inertial>", text[body:], flags=re.S))[1:]  # skip base
    for i, match in reversed(list(enumerate(blocks))):
        # repr of a Python float is the shortest round-trip decimal; numpy >= 2 would
        # print np.float64 as "np.float64(0.1)", which the URDF parser reads as 0.
        c = [repr(float(x)) for x in params.com[i]]
        ixx, iyy, izz = (repr(float(x)) for x in params.inertia[i])
        new = (f'<inertial><origin xyz="{c[0]} {c[1]} {c[2]}"/>'
               f'<mass value="{float(params.mass[i])!r}"/>'
               f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>'
               f"</inertial>")
        text = text[: body + match.start()] + new + text[body + match.end():]
    return text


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


class BulletArm:
    """The FARA-AT2 in its own PyBullet client.

    Args:
        dt: physics step [s].
        gui: open a window (``pybullet.GUI``) instead of ``pybullet.DIRECT``.
        params: link inertia to load instead of the file's (e.g. with a payload); the
            packaged URDF is rewritten to a temporary file for the load.
    """

    def __init__(self, dt: float, gui: bool = False, params: ArmParameters | None = None) -> None:
        self.dt = float(dt)
        self.client = -1
        if gui:
            # PyBullet's GUI calls exit() when it finds no X server; fail politely instead.
            _check_display()
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet")
        c = self.client  # a new client starts with an empty world
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=c)
        pb.setTimeStep(self.dt, physicsClientId=c)
        path = str(URDF_PATH)
        if params is not None:
            fd, path = tempfile.mkstemp(suffix=".urdf")
            with os.fdopen(fd, "w") as f:
                f.write(_urdf_with_inertia(params))
        try:
            self.body = pb.loadURDF(path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                    physicsClientId=c)
        finally:
            if params is not None:
                os.unlink(path)
        self.joints = list(range(N_JOINTS))
        for link in [-1, *self.joints]:
            pb.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=0.0, maxJointVelocity=1e6, physicsClientId=c)
        pb.setJointMotorControlArray(self.body, self.joints, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * N_JOINTS, physicsClientId=c)

    def reset(self, q: NDArray, qd: NDArray) -> None:
        """Set joint positions [rad] and velocities [rad/s], each (3,)."""
        for j in self.joints:
            pb.resetJointState(self.body, j, float(q[j]), float(qd[j]), physicsClientId=self.client)

    def step(self, tau: NDArray) -> None:
        """Apply joint torques (3,) [N·m] for one step; PyBullet forgets them afterwards."""
        pb.setJointMotorControlArray(self.body, self.joints, pb.TORQUE_CONTROL,
                                     forces=tau.tolist(), physicsClientId=self.client)
        pb.stepSimulation(physicsClientId=self.client)

    def state(self) -> tuple[NDArray, NDArray]:
        """Joint positions [rad] and velocities [rad/s], each (3,)."""
        states = pb.getJointStates(self.body, self.joints, physicsClientId=self.client)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        return q, qd

    def mass_matrix(self, q: NDArray) -> NDArray:
        """PyBullet's own W(q) (3, 3), for cross-checks."""
        return np.array(pb.calculateMassMatrix(self.body, q.tolist(), physicsClientId=self.client))

    def inverse_dynamics(self, q: NDArray, qd: NDArray, qdd: NDArray) -> NDArray:
        """PyBullet's own τ = W q̈ + Q q̇ + g (3,), for cross-checks."""
        return np.array(pb.calculateInverseDynamics(self.body, q.tolist(), qd.tolist(),
                                                    qdd.tolist(), physicsClientId=self.client))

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
        """Disconnect; safe to call more than once."""
        if self.client >= 0:
            if pb.getConnectionInfo(self.client)["isConnected"]:
                pb.disconnect(self.client)
            self.client = -1
