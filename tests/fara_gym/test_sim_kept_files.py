"""BulletWorld's kept URDF files (fara_gym/bullet_pool.py: ``_kept_file``) and a world whose
files cannot be written: the failure modes a long run or an odd machine meets."""

from __future__ import annotations

import os

import numpy as np
import pybullet as pb

from fara_gym import bullet_pool as sim
from fara_gym.model import ArmParameters, RobotModel
from fara_gym.sim import BulletWorld


def test_a_kept_file_removed_under_the_process_is_rewritten_without_clobbering_another(monkeypatch):
    # A long run's kept file can vanish (a /tmp cleaner removes old files one by one).
    # Rewriting it must not hand its name to the next new arm: PyBullet caches a file's
    # contents by name for a client's life (measured: a name rewritten with another arm
    # loads the first arm again), so one name must only ever hold one arm.
    monkeypatch.setattr(sim, "_KEPT_URDF", {})  # a folder of this test's own
    monkeypatch.setattr(sim, "_KEPT_DIR", [])
    base = ArmParameters.from_urdf()
    a, b, c = base.with_payload(1.0), base.with_payload(2.0), base.with_payload(3.0)
    first_a = sim.kept_urdf_file(a)
    sim.kept_urdf_file(b)
    os.remove(first_a)
    paths = [sim.kept_urdf_file(p) for p in (a, c)]
    assert paths[0] != paths[1]
    for p in (a, b, c):
        with open(sim.kept_urdf_file(p)) as f:
            assert f.read() == sim._arm_text(p)
    # And the arm loaded from A's file is A (not C): PyBullet's W(q) against the model's;
    # they agree to ~3e-16 relative (README), while 1 and 3 kg differ by percent.
    q = np.array([0.3, -0.7, 1.1])
    world = BulletWorld(0.001, [a], one_body_per_arm=True)  # not pooled: a fresh client
    try:
        np.testing.assert_allclose(world.mass_matrix(q), RobotModel(a).mass_matrix(q), rtol=1e-12)
    finally:
        world.close()


def test_a_world_whose_urdf_cannot_be_written_raises_that_error_and_leaks_no_client(monkeypatch, tmp_path):
    # No usable temporary folder: a world with a payload arm cannot write its URDF. The
    # OSError must surface as itself, not as an AttributeError of a close() that tried
    # to file the half-built world in the idle pool, and the client it connected must be
    # disconnected.
    import tempfile

    monkeypatch.setattr(sim, "_KEPT_URDF", {})
    monkeypatch.setattr(sim, "_KEPT_DIR", [])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "missing"))
    sim.drain_idle()  # an idle world of three arms would be handed out, needing no file
    probe = pb.connect(pb.DIRECT)  # PyBullet hands out the lowest free client id
    pb.disconnect(probe)
    idle_before = sim.idle_clients()
    try:
        BulletWorld(0.001, [None, ArmParameters.from_urdf().with_payload(2.0), None])
    except FileNotFoundError:
        pass
    else:
        raise AssertionError("the world was built without its URDF file")
    assert not pb.getConnectionInfo(probe)["isConnected"]
    assert sim.idle_clients() == idle_before


def _work_in_a_pool_worker(_):
    # A worker of a multiprocessing pool builds a world of several arms (a combined URDF
    # kept file) and exits as pool workers do: without running atexit.
    world = BulletWorld(0.001, [None] * 3)
    world.close()
    return sim._KEPT_DIR[1]


def test_the_kept_folders_of_finished_worker_processes_do_not_pile_up(monkeypatch, tmp_path):
    # Each process keeps its files in a folder of its own, removed at exit by atexit; a
    # multiprocessing worker (a Pool's, SubprocVecEnv's) exits without atexit, so every
    # worker left its folder in the temporary folder for good. The next process to make
    # its folder removes those of processes that are gone.
    import multiprocessing as mp

    import pytest

    if os.name != "posix" or "fork" not in mp.get_all_start_methods():
        pytest.skip("POSIX fork: the workers inherit this test's temporary folder")
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(sim, "_KEPT_URDF", {})
    monkeypatch.setattr(sim, "_KEPT_DIR", [])
    live = tmp_path / f"fara-gym-urdf-{os.getppid()}-x"  # a running process's: kept
    other = tmp_path / "fara-gym-urdf-abcdefgh"  # no process named in it: kept
    digits = tmp_path / "fara-gym-urdf-99999999"  # an older version's random name: kept
    for folder in (live, other, digits):
        folder.mkdir()
    sim.drain_idle()  # a forked worker would take an inherited idle world and write no file
    ctx = mp.get_context("fork")
    pool = ctx.Pool(2)
    try:
        left = set(pool.map(_work_in_a_pool_worker, range(4)))
    finally:
        pool.terminate()  # as `with Pool(...)` ends: the workers get no chance to clean up
        pool.join()
    assert left and all(os.path.isdir(f) and os.path.dirname(f) == str(tmp_path) for f in left)
    mine = sim.kept_urdf_file(ArmParameters.from_urdf().with_payload(1.0))  # this process's folder
    assert not any(os.path.exists(f) for f in left)
    assert os.path.isfile(mine) and live.is_dir() and other.is_dir() and digits.is_dir()


def test_a_world_of_packaged_arms_needs_no_temporary_folder(monkeypatch, tmp_path):
    # Packaged arms load from the packaged file itself: with no usable temporary folder
    # for the combined URDF, a world of them is one multibody per arm (the same numbers,
    # bit for bit), as before the combined layout, rather than no world at all.
    import tempfile

    sim.drain_idle()
    monkeypatch.setattr(sim, "_KEPT_URDF", {})
    monkeypatch.setattr(sim, "_KEPT_DIR", [])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "missing"))
    world = BulletWorld(0.001, [None] * 33)  # two lots: the second file fails as the first
    lone = BulletWorld(0.001, [None], one_body_per_arm=True)
    try:
        assert world.combined is None and len(world.bodies) == 33
        assert pb.getNumBodies(physicsClientId=world.client) == 33  # nothing half-loaded
        rng = np.random.default_rng(5)
        out, ref = np.empty((33, 6)), np.empty((1, 6))
        for _ in range(100):
            tau = rng.normal(0.0, 20.0, (33, 3))
            world.step(tau, out)
            lone.step(tau[7:8], ref)
            assert out[7].tobytes() == ref[0].tobytes()
    finally:
        world.close()
        lone.close()
        sim.drain_idle()


def test_a_plant_change_that_cannot_write_its_file_leaves_the_world_as_it_was(monkeypatch, tmp_path):
    # replace_arm removed the multibody (and the arm) before writing the new arm's file:
    # with that write failing, the world was left without arm 1 and every later step
    # failed. Now the file comes first, and the world steps on as a lone arm would.
    import tempfile

    sim.drain_idle()
    world = BulletWorld(0.001, [None] * 3)
    lone = BulletWorld(0.001, [None], one_body_per_arm=True)
    monkeypatch.setattr(sim, "_KEPT_URDF", {})
    monkeypatch.setattr(sim, "_KEPT_DIR", [])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "missing"))
    try:
        out, ref = np.empty((3, 6)), np.empty((1, 6))
        tau = np.full((3, 3), 3.0)
        for _ in range(20):
            world.step(tau, out)
            lone.step(tau[1:2], ref)
        try:
            world.replace_arm(1, ArmParameters.from_urdf().with_payload(2.0))
        except FileNotFoundError:
            pass
        else:
            raise AssertionError("the arm was replaced without its URDF file")
        for _ in range(20):
            world.step(tau, out)
            lone.step(tau[1:2], ref)
            assert out[1].tobytes() == ref[0].tobytes()
    finally:
        world.close()
        lone.close()
        sim.drain_idle()
