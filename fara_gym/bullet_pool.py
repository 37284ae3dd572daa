"""The speed machinery behind ``fara_gym.sim.BulletWorld``, none of which changes a number:
kept URDF files (one per distinct arm and per combined world, for the life of the
process), lots (up to ``ARMS_PER_BODY`` arms per multibody, a few calls per step per lot)
and the idle pool (closed envs' worlds handed to the next env with the same arms)."""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile

import numpy as np
import pybullet as pb

from fara_gym.assets import URDF_PATH
from fara_gym.model import N_JOINTS, ArmParameters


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


_URDF_CACHE: dict[bytes, str] = {}


def params_key(params: ArmParameters) -> bytes:
    return b"".join(np.ascontiguousarray(a).tobytes() for a in
                    (params.joint_origins, params.com, params.mass, params.inertia))


# Inertia from the file; visual shapes parsed once per world and shared by its arms.
_LOAD_FLAGS = pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
ARM_SPACING = 3.0  # m between the bases of the arms of one world (reach ≈ 0.7 m)


def _mount(i: int) -> tuple[float, float]:
    """(x, y) [m] of arm ``i``'s base in its world: a grid of 16 columns ``ARM_SPACING``
    apart (one place for both layouts: a lone-arm body and a combined file's mount)."""
    return ARM_SPACING * (i % 16), ARM_SPACING * (i // 16)


_KEPT_URDF: dict[tuple, str] = {}  # the files of kept_urdf_file, per distinct arm
_KEPT_DIR: list = []  # [pid, folder] of this process's kept files


def kept_urdf_file(params: ArmParameters | None) -> str:
    """The URDF file of the arm with ``params``' inertia (None: the packaged one), one
    path per distinct arm for the life of the process (deleted at exit), for bodies
    reloaded again and again in one client (``BulletWorld.replace_arm``): PyBullet keeps
    an entry per file *name* it has loaded until the client disconnects (measured 7.3 KB
    per load from a new temporary name, nothing from one it has seen)."""
    if params is None:
        return str(URDF_PATH)
    return _kept_file(("arm", params_key(params)), "arm", lambda: _arm_text(params))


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
    key = b"" if params is None else params_key(params)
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
    ``kept_urdf_file``, for the same reason)."""
    key = ("world", first, *(b"" if p is None else params_key(p) for p in params))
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


def load_world(client: int, params: list[ArmParameters | None]) -> tuple[list[int], list[int], list[list[int]]]:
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


def load_arm(client: int, path: str, index: int = 0) -> int:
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


def take_idle(key: tuple | None) -> tuple[int, tuple] | None:
    """An idle world (client, layout) of ``key`` (None: never pooled), or None."""
    idle = _IDLE.get(key) if key is not None else None
    return idle.pop() if idle else None


def keep_idle(key: tuple | None, client: int, layout: tuple, n_arms: int) -> bool:
    """File a closed world (its arms at rest) of ``key`` in the idle pool if it fits
    (None: never pooled); False if it does not (the caller disconnects it)."""
    if key is None or not (len(_IDLE.get(key, ())) < _IDLE_PER_KEY
                           and _idle_arms() + n_arms <= _IDLE_MAX_ARMS
                           and len(idle_clients()) < _IDLE_MAX_CLIENTS):
        return False
    _IDLE.setdefault(key, []).append((client, layout))
    return True


def lots(arm_body: list[int], arm_joints: list[list[int]],
         combined: list[int]) -> list[tuple[int, list[int], tuple, slice]]:
    """Per multibody of ``combined``: (body, its joints in arm order, placeholder slots for
    setJointMotorControlArray, its joints' entries of the flat list of an (n_arms, 3)
    array's values)."""
    out = []
    for body in combined:
        rows = [i for i, b in enumerate(arm_body) if b == body]
        every = [j for i in rows for j in arm_joints[i]]
        out.append((body, every, (0.0,) * len(every),
                    slice(N_JOINTS * rows[0], N_JOINTS * (rows[-1] + 1))))
    return out
