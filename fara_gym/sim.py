"""Thin PyBullet wrapper: one client per instance, the arm loaded as a pure torque plant.

Everything PyBullet adds beyond the rigid-body equations of the paper is switched off
here, once, so that a step is exactly semi-implicit Euler on ``W q̈ + Q q̇ + g = τ``:
the default velocity motors (they brake every joint), the default link damping of 0.04,
inertia recomputed from collision shapes, joint velocity caps.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
from collections import deque
from itertools import chain, repeat
from operator import itemgetter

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


_URDF_CACHE: dict[bytes, str] = {}


def _params_key(params: ArmParameters) -> bytes:
    return b"".join(np.ascontiguousarray(a).tobytes() for a in
                    (params.joint_origins, params.com, params.mass, params.inertia))


# Inertia from the file; visual shapes parsed once per world and shared by its arms.
_LOAD_FLAGS = pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
_TORQUE = pb.TORQUE_CONTROL
_UNUSED = (0.0,) * N_JOINTS  # setJointMotorControlArray's slots torque control ignores
_Q, _QD = itemgetter(0), itemgetter(1)  # q, q̇ of one joint's getJointStates entry
ARM_SPACING = 3.0  # m between the bases of the arms of one world (reach ≈ 0.7 m)


def _mount(i: int) -> tuple[float, float]:
    """(x, y) [m] of arm ``i``'s base in its world: a grid of 16 columns ``ARM_SPACING``
    apart (one place for both layouts: a lone-arm body and a combined file's mount)."""
    return ARM_SPACING * (i % 16), ARM_SPACING * (i // 16)


_KEPT_URDF: dict[tuple, str] = {}  # the files of _kept_urdf_file, per distinct arm
_KEPT_DIR: list = []  # [pid, folder] of this process's kept files


def _kept_urdf_file(params: ArmParameters | None) -> str:
    """The URDF file of the arm with ``params``' inertia (None: the packaged one), one
    path per distinct arm for the life of the process (deleted at exit), for bodies
    reloaded again and again in one client (``BulletWorld.replace_arm``): PyBullet keeps
    an entry per file *name* it has loaded until the client disconnects (measured 7.3 KB
    per load from a new temporary name, nothing from one it has seen)."""
    if params is None:
        return str(URDF_PATH)
    return _kept_file(("arm", _params_key(params)), "arm", lambda: _arm_text(params))


_KEPT_PREFIX = "fara-gym-urdf-"  # + the pid of the process the folder belongs to + "-"


def _remove_dead_folders() -> None:
    """Remove the kept folders of this user's processes that are gone: atexit removes a
    process's own, but a multiprocessing worker (a Pool's, SubprocVecEnv's) exits without
    running atexit, so each worker's folder stayed behind for good. POSIX only (there
    ``os.kill(pid, 0)`` only asks whether the process exists)."""
    if os.name != "posix":
        return
    root = tempfile.gettempdir()
    try:
        entries = list(os.scandir(root))
    except OSError:
        return
    for entry in entries:
        pid, dash, _ = entry.name[len(_KEPT_PREFIX):].partition("-")
        if not (entry.name.startswith(_KEPT_PREFIX) and pid.isdigit() and dash):
            continue  # not a folder of this naming (an older version's names no process)
        try:
            if entry.stat(follow_symlinks=False).st_uid != os.getuid() or not entry.is_dir(follow_symlinks=False):
                continue
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(entry.path, ignore_errors=True)
        except OSError:  # alive under another user, or the entry went away meanwhile
            continue


def _kept_file(key: tuple, stem: str, text) -> str:
    """This process's kept file for ``key`` (written from ``text()`` the first time)."""
    path = _KEPT_URDF.get(key)
    if path is not None and os.path.isfile(path) and _KEPT_DIR[0] == os.getpid():
        return path
    if not _KEPT_DIR or _KEPT_DIR[0] != os.getpid() or not os.path.isdir(_KEPT_DIR[1]):
        # Per process: a forked child must not share (or delete at its exit) its parent's.
        _remove_dead_folders()
        folder = tempfile.mkdtemp(prefix=f"{_KEPT_PREFIX}{os.getpid()}-")
        atexit.register(shutil.rmtree, folder, True)
        _KEPT_DIR[:] = [os.getpid(), folder]
        _KEPT_URDF.clear()
    # A vanished file is rewritten under its own name: PyBullet caches a file's contents by
    # name for a client's life, so a name must only ever hold one arm (a new name per new
    # key: len() counts every key of this folder, the rewritten one included).
    path = _KEPT_URDF.get(key) or os.path.join(_KEPT_DIR[1], f"{stem}_{len(_KEPT_URDF)}.urdf")
    fd, tmp = tempfile.mkstemp(suffix=".urdf", dir=_KEPT_DIR[1])
    with os.fdopen(fd, "w") as f:
        f.write(text())
    os.replace(tmp, path)  # whole or not at all: a reader never sees a torn file
    _KEPT_URDF[key] = path
    return path


def _arm_text(params: ArmParameters | None) -> str:
    """The URDF text of the arm with ``params``' inertia (None: the packaged one), built
    once per distinct parameters and process."""
    key = b"" if params is None else _params_key(params)
    text = _URDF_CACHE.get(key)
    if text is None:
        text = _URDF_CACHE[key] = URDF_PATH.read_text() if params is None else _urdf_with_inertia(params)
    return text


_NAMED = re.compile(r'(<(?:link|joint|parent|child)\s+(?:name|link)=")(\w+)(")')
_MATERIAL = re.compile(r'<material name="(\w+)">\s*<color[^>]*/>\s*</material>')


def _combined_text(params: list[ArmParameters | None], first: int = 0) -> str:
    """One URDF of every arm of a world: a massless-in-effect fixed root ``world`` and
    arm i's links and joints (names suffixed ``_i``) mounted on it by a fixed joint at its
    place on the grid. A fixed base's subtrees do not interact in PyBullet's dynamics, so
    each arm's numbers are a lone arm's, bit for bit (tested)."""
    arms, materials = [], {}
    for i, p in enumerate(params, start=first):
        text = _arm_text(p)
        body = text[text.index("<robot"):]
        inner = body[body.index(">") + 1:body.rindex("</robot>")]
        # Materials are document-wide names: declared once, not per arm.
        for m in _MATERIAL.finditer(inner):
            materials.setdefault(m.group(1), m.group(0))
        inner = _MATERIAL.sub("", inner)
        inner = _NAMED.sub(lambda m: f"{m.group(1)}{m.group(2)}_{i}{m.group(3)}", inner)
        x, y = _mount(i)
        arms.append(f'{inner}<joint name="mount_{i}" type="fixed"><parent link="world"/>'
                    f'<child link="base_{i}"/><origin xyz="{x!r} {y!r} 0"/></joint>')
    root = ('<link name="world"><inertial><origin xyz="0 0 0"/><mass value="1.0"/>'
            '<inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>')
    return ('<?xml version="1.0"?><robot name="fara_at2_world">' + "".join(materials.values())
            + root + "".join(arms) + "</robot>")


def _kept_combined_file(params: list[ArmParameters | None], first: int = 0) -> str:
    """The combined URDF (``_combined_text``) of these arms, arms ``first``… of a world,
    one file per distinct list of arms for the life of the process (as
    ``_kept_urdf_file``, for the same reason)."""
    key = ("world", first, *(b"" if p is None else _params_key(p) for p in params))
    return _kept_file(key, "world", lambda: _combined_text(params, first))


# Arms per multibody: PyBullet's getJointStates fails on a body of 128 joints or more
# (measured: 31 arms, 124 joints with the fixed mounts, work; 32 do not).
ARMS_PER_BODY = 31


def _make_torque_plant(client: int, body: int, joints: list[int]) -> None:
    """Switch off what PyBullet adds to every link of ``body`` and the velocity motors of
    ``joints`` (the module docstring), and its collisions."""
    for link in range(-1, pb.getNumJoints(body, physicsClientId=client)):
        pb.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0,
                          jointDamping=0.0, maxJointVelocity=1e6, physicsClientId=client)
        pb.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=client)
    pb.setJointMotorControlArray(body, joints, pb.VELOCITY_CONTROL,
                                 forces=[0.0] * len(joints), physicsClientId=client)


def _load_world(client: int, params: list[ArmParameters | None]) -> tuple[list[int], list[int], list[list[int]]]:
    """Load the arms of a world, ``ARMS_PER_BODY`` at a time, each lot as one multibody
    (``_combined_text``), into ``client`` as pure torque plants; returns the body ids, the
    body of each arm and each arm's three joint indices in its body."""
    bodies, arm_body, arm_joints = [], [], []
    firsts = range(0, len(params), ARMS_PER_BODY)
    # Every file before any load: a write that fails (OSError) leaves the client empty.
    paths = [_kept_combined_file(params[first:first + ARMS_PER_BODY], first) for first in firsts]
    for first, path in zip(firsts, paths):
        lot = params[first:first + ARMS_PER_BODY]
        body = pb.loadURDF(path, [0.0, 0.0, 0.0], useFixedBase=True,
                           flags=_LOAD_FLAGS, physicsClientId=client)
        index = {pb.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
                 for j in range(pb.getNumJoints(body, physicsClientId=client))}
        joints = [[index[f"joint{k + 1}_{i}"] for k in range(N_JOINTS)]
                  for i in range(first, first + len(lot))]
        _make_torque_plant(client, body, [j for js in joints for j in js])
        bodies.append(body)
        arm_body += [body] * len(lot)
        arm_joints += joints
    return bodies, arm_body, arm_joints


def _load_arm(client: int, path: str, index: int = 0) -> int:
    """Load arm ``index`` of a world from the URDF at ``path`` into ``client`` as a pure
    torque plant; returns its body id.

    Arms stand on a grid ``ARM_SPACING`` apart (arm 0 at the origin): overlapping arms
    would cost the broadphase N² pairs at every step (measured: 64 arms at one point 3.4×
    slower per arm than spread out), and a fixed base's position does not enter PyBullet's
    joint-space dynamics (bit for bit the numbers of a lone arm at the origin, tested).
    Collision filtering is off, so arms never touch whatever their poses."""
    base = [*_mount(index), 0.0]
    body = pb.loadURDF(path, base, useFixedBase=True, flags=_LOAD_FLAGS,
                       physicsClientId=client)
    _make_torque_plant(client, body, list(range(N_JOINTS)))
    return body


# Idle worlds of closed envs, keyed by the arms' parameters: PyBullet's connect costs
# ~20 ms and a URDF load ~2 ms, which is what made gym.make("FaraAT2-v0") slow; a closed
# env's world (its arms reset to q = q̇ = 0, as after a load) is handed to the next env
# built with the same arms. Bounded, and disconnected at exit.
_IDLE: dict[tuple[bytes, ...], list[tuple[int, tuple]]] = {}  # key -> [(client, layout)]
_IDLE_PER_KEY = 2
_IDLE_MAX_ARMS = 256
# And in clients: each costs ~28 MB resident however few arms it holds (measured), so 256
# idle one-arm worlds (closed envs of distinct payloads) held ~7 GB.
_IDLE_MAX_CLIENTS = 8


def idle_clients() -> set[int]:
    """PyBullet clients of closed envs kept for reuse (no env holds them)."""
    return {c for worlds in _IDLE.values() for c, _ in worlds}


def drain_idle() -> None:
    """Disconnect every idle world (at exit, or to free them)."""
    for worlds in _IDLE.values():
        for c, _ in worlds:
            if pb.getConnectionInfo(c)["isConnected"]:
                pb.disconnect(c)
    _IDLE.clear()


atexit.register(drain_idle)


def _idle_arms() -> int:
    return sum(len(arm_body) if bodies is None else len(bodies)
               for worlds in _IDLE.values() for _, (bodies, _, arm_body, _) in worlds)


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
    (``_combined_text``: each arm a subtree of a fixed root), so a step is one
    ``setJointMotorControlArray`` and one ``getJointStates`` per lot of 31 arms and one
    ``stepSimulation`` (three calls up to 31 arms) instead of two calls per arm. The subtrees of a fixed base do not interact, and the arms do not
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
        self._arm_keys = [b"" if p is None else _params_key(p) for p in params]
        # Worlds forced to one body per arm (measurements of that layout) are not pooled:
        # the pool hands out a world of the usual layout for the same key.
        self._key = None if gui or one_body_per_arm else (repr(self.dt).encode(), *self._arm_keys)
        idle = _IDLE.get(self._key) if self._key is not None else None
        if idle:
            self.client, layout = idle.pop()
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
                world = _load_world(c, params) if self.n_arms > 1 and not one_body_per_arm else None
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
        paths = paths or [_kept_urdf_file(p) for p in self._params]
        return [_load_arm(self.client, path, i) for i, path in enumerate(paths)]

    def _set_layout(self, bodies: list[int] | None, combined: list[int] | None,
                    arm_body: list[int] | None = None, arm_joints: list[list[int]] | None = None) -> None:
        """Either ``bodies`` (one multibody per arm, joints 0–2 each) or ``combined`` (the
        multibodies of lots of arms, arm i in ``arm_body[i]`` with joints ``arm_joints[i]``)."""
        self.bodies, self.combined = bodies, combined
        self.arm_body, self.arm_joints = arm_body, arm_joints
        if combined is not None:
            # Per multibody: (body, its joints in arm order, placeholder slots for
            # setJointMotorControlArray, its joints' entries of the flat list of an
            # (n_arms, 3) array's values).
            self.lots: list[tuple[int, list[int], tuple, slice]] = []
            for body in combined:
                rows = [i for i, b in enumerate(arm_body) if b == body]
                every = [j for i in rows for j in arm_joints[i]]
                self.lots.append((body, every, (0.0,) * len(every),
                                  slice(N_JOINTS * rows[0], N_JOINTS * (rows[-1] + 1))))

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
        key = b"" if params is None else _params_key(params)
        if self._arm_keys[i] == key:
            return
        c = self.client
        # Every file before any body is removed: a write that fails (OSError) leaves the
        # world as it was. The same file for the same arm every time: a fresh temporary
        # name per reload grew the client's memory at every payload change (_kept_urdf_file).
        path = _kept_urdf_file(params)
        if self.combined is not None:
            paths = [_kept_urdf_file(p) for p in self._params]
            states = [BulletWorld.state(self, k) for k in range(self.n_arms)]
            for body in self.combined:
                pb.removeBody(body, physicsClientId=c)
            self._set_layout(self._load_bodies(paths), None)
            for k, (q, qd) in enumerate(states):
                BulletWorld.reset(self, k, q, qd)
        pb.removeBody(self.bodies[i], physicsClientId=c)
        self.bodies[i] = _load_arm(c, path, i)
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
        # Positional arguments only: PyBullet's keyword parsing cost ~0.6 µs of each
        # ~1.5 µs setJointMotorControlArray call and ~0.35 µs of each getJointStates
        # (measured). Torque control reads only ``forces``; the target and gain slots
        # before ``physicsClientId`` are parsed and ignored (pybullet.c), so ``unused``.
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
        idle = _IDLE.setdefault(self._key, []) if self._key is not None else None
        if (idle is not None and len(idle) < _IDLE_PER_KEY
                and _idle_arms() + self.n_arms <= _IDLE_MAX_ARMS
                and len(idle_clients()) < _IDLE_MAX_CLIENTS):
            zeros = np.zeros(N_JOINTS)
            for i in range(self.n_arms):
                BulletWorld.reset(self, i, zeros, zeros)  # BulletArm.reset takes no index
            idle.append((c, (self.bodies, self.combined, self.arm_body, self.arm_joints)))
        else:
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
            from the packaged URDF rewritten once per distinct arm (``_kept_urdf_file``).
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


