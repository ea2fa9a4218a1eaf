"""vfield.FieldBank: loading, the file as the interface, deform / deform_object semantics, errors, pickling."""

from __future__ import annotations

import json
import multiprocessing
import pickle
import threading
import time

import numpy as np
import pytest

import vfield
from conftest import inside_mask, points_in_box


def test_save_load_round_trip_and_file_bytes(bank_path, tmp_path):
    bank = vfield.FieldBank.load(bank_path)
    assert bank.path is not None and bank.path.name == "bank.safetensors"
    assert (bank.groups, bank.variants, bank.class_name) == (3, 2, "Car")
    assert bank.to_bytes() == bank_path.read_bytes()
    again = tmp_path / "again.safetensors"
    bank.save(again)
    assert again.read_bytes() == bank_path.read_bytes()
    assert vfield.FieldBank.from_bytes(bank_path.read_bytes()).to_bytes() == bank.to_bytes()
    assert "FieldBank(class=\"Car\", groups=3, variants=2" in repr(bank)


def test_the_file_reads_with_safetensors(bank_path):
    """The bank file is the interface: safetensors' numpy loader gives the same fields, roots and metadata."""
    safetensors_numpy = pytest.importorskip("safetensors.numpy")
    from safetensors import safe_open

    bank = vfield.FieldBank.load(bank_path)
    tensors = safetensors_numpy.load_file(str(bank_path))
    assert tensors["fields"].dtype == np.float32
    assert tensors["fields"].shape == (3, 2, len(bank.roots), 3)
    np.testing.assert_array_equal(tensors["fields"], bank.fields)
    np.testing.assert_array_equal(tensors["roots"], bank.roots)
    with safe_open(str(bank_path), "np") as f:
        assert f.metadata() == bank.metadata
    assert bank.metadata["class"] == "Car"


def test_roots_are_in_the_documented_order(bank_path):
    """x-major: root (ix, iy, iz) at (ix * ny + iy) * nz + iz, cell centres of the default box."""
    from vfield_numpy_ref import lattice_roots

    bank = vfield.FieldBank.load(bank_path)
    p = bank.params
    np.testing.assert_allclose(bank.roots, lattice_roots(p["t"], np.array(p["default_box"])), atol=1e-6)


def test_deform_moves_one_eligible_car_along_rays_within_eps(scene):
    points, boxes = scene
    bank = vfield.FieldBank.random(3, 2, seed=1)
    out, fields = bank.deform(points, boxes, seed=5)
    assert out.dtype == np.float32 and out.shape == points.shape
    assert fields.dtype == np.int64 and fields.shape == (3, 2)
    chosen = np.flatnonzero(fields[:, 0] >= 0)
    assert len(chosen) == 1
    i = chosen[0]
    assert 0 <= fields[i, 0] < 3 and 0 <= fields[i, 1] < 2
    assert fields[i, 0] == bank.group_of(boxes[i])
    moved = np.any(out != points, axis=1)
    assert moved.sum() > 0
    assert not np.any(moved & ~inside_mask(points, boxes[i]))
    np.testing.assert_array_equal(out[:, 3], points[:, 3])
    d = out[:, :3].astype(np.float64) - points[:, :3]
    u = points[:, :3].astype(np.float64)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    along = np.einsum("nc,nc->n", d, u)
    np.testing.assert_allclose(d[moved], along[moved, None] * u[moved], atol=1e-5)
    assert np.linalg.norm(d, axis=1).max() <= bank.params["eps"] + 1e-5


@pytest.mark.parametrize("slide", ["away", "toward"])
def test_a_one_sided_bank_moves_points_one_way_and_says_so(scene, slide):
    points, boxes = scene
    both = vfield.FieldBank.random(3, 2, seed=1)
    bank = vfield.FieldBank.random(3, 2, seed=1, slide=slide)
    assert both.params["slide"] == "both" and bank.params["slide"] == slide
    assert both.metadata["format_version"] == "1" and "slide" not in both.metadata
    assert bank.metadata["format_version"] == "2" and bank.metadata["slide"] == slide
    # The side survives the file.
    assert vfield.FieldBank.from_bytes(bank.to_bytes()).params["slide"] == slide
    u = points[:, :3].astype(np.float64)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    out_b, fields_b = both.deform(points, boxes, seed=5, fraction=1.0)
    out, fields = bank.deform(points, boxes, seed=5, fraction=1.0)
    np.testing.assert_array_equal(fields, fields_b)
    along_b = np.einsum("nc,nc->n", out_b[:, :3].astype(np.float64) - points[:, :3], u)
    along = np.einsum("nc,nc->n", out[:, :3].astype(np.float64) - points[:, :3], u)
    # The same fields, the other side clipped to zero: max(d, 0) or min(d, 0) of the two-sided slide.
    keep = np.maximum(along_b, 0.0) if slide == "away" else np.minimum(along_b, 0.0)
    np.testing.assert_allclose(along, keep, atol=2e-5)
    assert (np.abs(along_b) > 1e-3).sum() > (np.abs(along) > 1e-3).sum() > 0
    with pytest.raises(ValueError, match="sideways"):
        vfield.FieldBank.random(1, 1, slide="sideways")


def _learned_like(tmp_path, name, seed0, detector, eps="0.3"):
    """A random bank with the per-variant stats and the detector that `vfield learn` writes, as a file."""
    safetensors_numpy = pytest.importorskip("safetensors.numpy")
    bank = vfield.FieldBank.random(3, 2, seed=seed0)
    meta = dict(bank.metadata)
    meta.update(eps=eps, detector_config=detector, detector_sha256=detector + "-sha", frames="300",
                seeds=f"[{seed0},{seed0 + 1}]", epochs="[5,5]", final_l_adv="[0.5,0.25]", final_asr="[12.5,null]")
    path = tmp_path / f"{name}.safetensors"
    safetensors_numpy.save_file({"fields": bank.fields, "roots": bank.roots}, str(path), metadata=meta)
    return vfield.FieldBank.load(path)


def test_pooled_banks_keep_each_variant_and_its_detector(scene, tmp_path):
    a, b = _learned_like(tmp_path, "a", 10, "det-a"), _learned_like(tmp_path, "b", 20, "det-b")
    p = vfield.FieldBank.pool([a, b])
    assert (p.groups, p.variants) == (3, 4)
    np.testing.assert_array_equal(p.fields, np.concatenate([a.fields, b.fields], axis=1))
    m = p.metadata
    assert m["format_version"] == "3" and m["detector_config"] == "pooled"
    assert json.loads(m["variant_detector_config"]) == ["det-a", "det-a", "det-b", "det-b"]
    assert json.loads(m["seeds"]) == [10, 11, 20, 21] and json.loads(m["final_asr"]) == [12.5, None, 12.5, None]
    assert "a.safetensors (learned against det-a)" in m["learn_config"]
    assert vfield.FieldBank.from_bytes(p.to_bytes()).to_bytes() == p.to_bytes()
    # Variant 2 + n of the pool is variant n of b: the same points move the same way.
    points, boxes = scene
    g = b.group_of(boxes[0])
    np.testing.assert_array_equal(p.deform_object(points, boxes[0], g, 3), b.deform_object(points, boxes[0], g, 1))
    # What does not pool is refused, naming the bank.
    with pytest.raises(vfield.VfieldError, match="two or more"):
        vfield.FieldBank.pool([a])
    with pytest.raises(vfield.VfieldError, match="already pooled"):
        vfield.FieldBank.pool([a, a])
    with pytest.raises(vfield.VfieldError, match=r"<bank 1>: .*per-variant stats"):
        vfield.FieldBank.pool([a, vfield.FieldBank.random(3, 2)])
    with pytest.raises(vfield.VfieldError, match="`eps` differs"):
        vfield.FieldBank.pool([a, _learned_like(tmp_path, "wide", 30, "det-c", eps="0.6")])


def test_the_same_seed_gives_the_same_bytes(scene):
    points, boxes = scene
    bank = vfield.FieldBank.random(3, 2, seed=1)
    a, fa = bank.deform(points, boxes, seed=42, fraction=0.5)
    b, fb = bank.deform(points, boxes, seed=42, fraction=0.5)
    assert a.tobytes() == b.tobytes() and fa.tobytes() == fb.tobytes()
    outs = {bank.deform(points, boxes, seed=s)[0].tobytes() for s in range(8)}
    assert len(outs) > 1
    assert len({bank.deform(points, boxes)[0].tobytes() for _ in range(8)}) > 1  # seed=None: fresh draws


def test_fraction_eligible_and_min_points(scene, rng):
    points, boxes = scene
    bank = vfield.FieldBank.random(3, 2, seed=1)
    _, fields = bank.deform(points, boxes, seed=0, fraction=1.0)
    assert np.all(fields[:, 0] >= 0)
    _, fields = bank.deform(points, boxes, seed=0, fraction=0.0)
    assert np.all(fields == -1)
    eligible = np.array([False, True, False])
    for s in range(10):
        out, fields = bank.deform(points, boxes, seed=s, eligible=eligible)
        assert list(fields[:, 0] >= 0) == [False, True, False]
    # A box with fewer than min_points points is never chosen.
    sparse = np.concatenate([points_in_box(boxes[0], bank.min_points - 1, rng)])
    _, fields = bank.deform(sparse, boxes[:1], seed=0, fraction=1.0)
    assert np.all(fields == -1)


@pytest.mark.parametrize("extra", [0, 1, 3])
def test_extra_columns_and_order_are_kept(extra, rng):
    box = np.array([15.0, 1.0, -0.8, 3.9, 1.6, 1.56, 0.4])
    points = points_in_box(box, 500, rng, extra=extra)
    bank = vfield.FieldBank.random(1, 1, seed=3)
    out = bank.deform_object(points, box, 0, 0)
    assert out.shape == points.shape
    np.testing.assert_array_equal(out[:, 3:], points[:, 3:])
    assert np.any(out[:, :3] != points[:, :3])
    # Strided input (a column slice) gives the same answer as a contiguous copy.
    wide = np.column_stack([points, np.zeros((500, 2), np.float32)])
    np.testing.assert_array_equal(bank.deform_object(wide[:, : 3 + extra], box, 0, 0), out)


def test_deform_object_is_deterministic_and_matches_deform(scene):
    points, boxes = scene
    bank = vfield.FieldBank.random(3, 2, seed=1)
    out, fields = bank.deform(points, boxes, seed=11)
    i = int(np.flatnonzero(fields[:, 0] >= 0)[0])
    again = bank.deform_object(points, boxes[i], int(fields[i, 0]), int(fields[i, 1]))
    np.testing.assert_array_equal(again, out)
    assert bank.deform_object(points, boxes[i], 0, 1).tobytes() == bank.deform_object(points, boxes[i], 0, 1).tobytes()


def test_bad_input_raises_python_exceptions(scene, tmp_path):
    points, boxes = scene
    bank = vfield.FieldBank.random(3, 2, seed=1)
    with pytest.raises(TypeError, match="float32"):
        bank.deform(points.astype(np.float64), boxes)
    with pytest.raises(TypeError, match="float32"):
        bank.deform([[1.0, 2.0, 3.0]], boxes)
    with pytest.raises(vfield.VfieldError, match=r"\[N, 3 \+ C\]"):
        bank.deform(points[:, :2].copy(), boxes)
    with pytest.raises(vfield.VfieldError, match=r"\[M, 7\]"):
        bank.deform(points, boxes[:, :6])
    bad = boxes.copy()
    bad[1, 3] = np.nan
    with pytest.raises(vfield.VfieldError, match="box 1 is not finite"):
        bank.deform(points, bad)
    with pytest.raises(vfield.VfieldError, match="box_format"):
        bank.deform(points, boxes, box_format="kitti")
    with pytest.raises(vfield.VfieldError, match="eligible has 2 entries for 3 boxes"):
        bank.deform(points, boxes, eligible=np.array([True, False]))
    with pytest.raises(vfield.VfieldError, match="fraction"):
        bank.deform(points, boxes, fraction=1.5)
    with pytest.raises(vfield.VfieldError, match="group 3"):
        bank.deform_object(points, boxes[0], 3, 0)
    with pytest.raises(FileNotFoundError, match="nope.safetensors"):
        vfield.FieldBank.load(tmp_path / "nope.safetensors")
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(bank.to_bytes()[:100])
    with pytest.raises(vfield.VfieldError, match="corrupt.safetensors"):
        vfield.FieldBank.load(corrupt)
    with pytest.raises(vfield.VfieldError, match="exceeds eps"):
        vfield.FieldBank.from_fields(np.full((1, 1, len(bank.roots), 3), 0.5, np.float32))
    assert issubclass(vfield.VfieldError, ValueError)


def test_pickles_as_its_path_or_its_bytes(bank_path):
    bank = vfield.FieldBank.load(bank_path)
    back = pickle.loads(pickle.dumps(bank))
    assert back.path == bank.path and back.to_bytes() == bank.to_bytes()
    assert str(bank_path.name).encode() in pickle.dumps(bank)  # by path, not by its 2 MB of bytes
    assert len(pickle.dumps(bank)) < 1000
    memory = vfield.FieldBank.random(1, 1, seed=2)
    assert pickle.loads(pickle.dumps(memory)).to_bytes() == memory.to_bytes()


def _worker_deform(bank, points, boxes, seed):
    return bank.deform(points, boxes, seed=seed)[0]


def test_a_spawned_worker_reloads_the_bank(bank_path, scene):
    """What a PyTorch DataLoader in spawn mode does: the bank crosses by pickle, the worker reloads it."""
    points, boxes = scene
    bank = vfield.FieldBank.load(bank_path)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        remote = pool.apply(_worker_deform, (bank, points, boxes, 9))
    np.testing.assert_array_equal(remote, bank.deform(points, boxes, seed=9)[0])


def gil_stall(work):
    """Runs `work` in a thread while this one keeps taking time stamps; returns the longest stretch of the call
    (its own start and end included) with no stamp, and the call's duration. With the GIL held for the whole
    call, the stretch is the call; released, it is a switch interval or the copies around the work."""
    span = {}
    done = threading.Event()

    def run():
        span["start"] = time.perf_counter()
        work()
        span["end"] = time.perf_counter()
        done.set()

    stamps = []
    thread = threading.Thread(target=run)
    thread.start()
    while not done.is_set():
        stamps.append(time.perf_counter())
    thread.join()
    inside = [t for t in stamps if span["start"] < t < span["end"]]
    edges = np.array([span["start"], *inside, span["end"]])
    return float(np.diff(edges).max()), span["end"] - span["start"]


def test_the_gil_is_released_during_the_work(rng):
    """A Python thread keeps running while another thread's deform_object works on 4 M points."""
    box = np.array([15.0, 1.0, -0.8, 3.9, 1.6, 1.56, 0.4])
    points = points_in_box(box, 4_000_000, rng, extra=1)
    bank = vfield.FieldBank.random(1, 1, seed=3)
    stall, call = gil_stall(lambda: bank.deform_object(points, box, 0, 0))
    assert stall < 0.5 * call, (stall, call)


def test_the_gil_check_sees_a_held_gil():
    """The check above can fail: a C call that keeps the GIL (usleep through ctypes.PyDLL) stalls the thread."""
    ctypes = pytest.importorskip("ctypes")
    usleep = ctypes.PyDLL(None).usleep
    stall, call = gil_stall(lambda: usleep(200_000))
    # No stamp for the whole sleep: compared with the sleep itself, not with the call, which a loaded machine
    # stretches by the time the thread waits to run again (0.20 s of stall in a 0.26 s call, seen with two
    # trainings on the two cores).
    assert stall > 0.95 * 0.2, (stall, call)
