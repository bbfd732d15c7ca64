"""Built-in plants (Helios), the registry cache, the alpha-mask tessellation and mesh files."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from sslnbv.world.alphamask import tessellate_masked
from sslnbv.world.mesh import ORGANS, toy_plant, triangle_areas
from sslnbv.world.meshfile import Y_UP_TO_Z_UP, load_mesh_file
from sslnbv.world.plants import PLANT_IDS, TOY_ID, build_plant, load_plant, plant_spec

trimesh = pytest.importorskip("trimesh")


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("sslnbv-cache"))


@pytest.fixture(autouse=True)
def _cache_env(cache_dir: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SSLNBV_CACHE", cache_dir)


@pytest.fixture(scope="module")
def plants() -> dict:
    """A few built-in plants from the shared plant cache, built into it where it lacks
    them (the rest of the file reuses them; ``test_cache_hit_is_identical_and_fast``
    checks a cached plant against a fresh build)."""
    return {pid: load_plant(pid) for pid in ("T1", "T2", "T6", "T7", "P1")}


def _leaf_area(mesh) -> float:
    leaf = mesh.organ == ORGANS.index("leaf")
    return float(triangle_areas(mesh.vertices, mesh.triangles[leaf]).sum())


def test_registry_ids_and_classes() -> None:
    tomatoes = [f"T{i}" for i in range(1, 11)] + ["RT1", "RT2", "RT3"]
    assert PLANT_IDS == tuple(tomatoes + ["P1", "P2", "P3"])
    classes = [plant_spec(p).plant_class for p in PLANT_IDS]
    assert classes == ["A"] * 5 + ["B"] * 5 + ["R"] * 3 + ["P"] * 3
    assert {plant_spec(p).species for p in tomatoes} == {"tomato"}
    assert {plant_spec(p).species for p in PLANT_IDS[13:]} == {"pepper"}
    for pid in PLANT_IDS:  # the workspace holds plants up to 0.7 m
        assert 0.4 <= plant_spec(pid).target_height_m <= 0.7
    # RW's plants are grown apart from S1's (own seeds) and older than any of them
    s1_specs = [plant_spec(p) for p in tomatoes[:10]]
    for pid in ("RT1", "RT2", "RT3"):
        spec = plant_spec(pid)
        assert spec.seed not in {s.seed for s in s1_specs}
        assert spec.age_days > max(s.age_days for s in s1_specs)


def test_rw_tests_on_plants_no_s1_network_has_seen() -> None:
    from sslnbv.world.scenarios import get_scenario

    assert set(get_scenario("rw").plants).isdisjoint(get_scenario("s1").plants)


def test_tomato_leaves_alternate_near_180_degrees() -> None:
    key = "mainstem.phytomer_parameters.internode.phyllotactic_angle"
    for pid in PLANT_IDS[:10]:
        lo, hi = dict(plant_spec(pid).overrides)[key]
        assert 160 <= lo < hi <= 200, pid


def test_range_override_sets_a_uniform_distribution() -> None:
    from sslnbv.world.helios import apply_overrides

    base = {"internode": {"angle": {"distribution": "constant", "parameters": [137.5]}}}
    out = apply_overrides(base, {"s.internode.angle": (170, 190)}, "s")
    assert out["internode"]["angle"] == {"distribution": "uniform", "parameters": [170.0, 190.0]}
    assert base["internode"]["angle"]["parameters"] == [137.5]  # the input is left alone
    with pytest.raises(ValueError, match="a range is"):
        apply_overrides(base, {"s.internode.angle": (1, 2, 3)}, "s")


def test_unknown_id_lists_valid_ids() -> None:
    with pytest.raises(ValueError, match="T1.*P3"):
        load_plant("T11")


def test_toy_id_needs_no_helios() -> None:
    mesh = load_plant(TOY_ID)
    np.testing.assert_array_equal(mesh.vertices, toy_plant().vertices)


def test_builtin_plants_are_labelled_and_sized(plants: dict) -> None:
    for pid, mesh in plants.items():
        assert len(mesh.triangles) > 1000, pid
        assert 0.4 <= mesh.height_m <= 0.6, pid
        assert abs(mesh.height_m - plant_spec(pid).target_height_m) < 1e-3, pid
        organs = {ORGANS[i] for i in np.unique(mesh.organ)}
        assert {"leaf", "stem"} <= organs, (pid, organs)
        assert mesh.plant_class == plant_spec(pid).plant_class
        assert abs(mesh.vertices[:, 2].min()) < 1e-9  # base on the ground
        centre = (mesh.vertices[:, :2].min(0) + mesh.vertices[:, :2].max(0)) / 2
        np.testing.assert_allclose(centre, 0, atol=1e-6)


def test_class_b_is_bigger_than_class_a(plants: dict) -> None:
    a = [plants[p] for p in ("T1", "T2")]
    b = [plants[p] for p in ("T6", "T7")]
    assert np.mean([_leaf_area(m) for m in b]) > np.mean([_leaf_area(m) for m in a])
    assert np.mean([len(m.triangles) for m in b]) > np.mean([len(m.triangles) for m in a])
    assert any((m.organ == ORGANS.index("fruit")).any() for m in b)  # trusses with fruit


def test_leaves_follow_the_mask(plants: dict) -> None:
    for pid, mesh in plants.items():
        patch, masked = mesh.meta["leaf_patch_area_m2"], mesh.meta["leaf_masked_area_m2"]
        assert masked < 0.9 * patch, (pid, masked, patch)
        assert masked == pytest.approx(_leaf_area(mesh), rel=1e-3)


def test_cache_hit_is_identical_and_fast(plants: dict, cache_dir: str) -> None:
    assert not list(Path(cache_dir).rglob("T1-*"))  # this file's own cache: T1 not in it
    t0 = time.perf_counter()
    fresh = build_plant("T1")  # built, and stored in the cache
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    cached = load_plant("T1")
    t_hit = time.perf_counter() - t0
    for m in (fresh, cached):
        np.testing.assert_array_equal(m.vertices, plants["T1"].vertices)
        np.testing.assert_array_equal(m.triangles, plants["T1"].triangles)
        np.testing.assert_array_equal(m.organ, plants["T1"].organ)
    assert t_hit < t_build / 2, (t_hit, t_build)


def test_same_seed_same_plant_other_seed_other_plant() -> None:
    from sslnbv.world.helios import build_helios_plant

    a = build_helios_plant("a", "pepper", 40, 3, 0.5)
    b = build_helios_plant("b", "pepper", 40, 3, 0.5)
    c = build_helios_plant("c", "pepper", 40, 4, 0.5)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


def test_tessellation_follows_a_half_mask(tmp_path) -> None:
    from PIL import Image

    rgba = np.zeros((32, 64, 4), np.uint8)
    rgba[:, :32, 3] = 255  # left half opaque
    path = tmp_path / "half.png"
    Image.fromarray(rgba).save(path)
    # a 2 x 1 m quad as two triangles, UV over the whole texture
    xyz = np.array([[[0, 0, 0], [2, 0, 0], [2, 1, 0]], [[0, 0, 0], [2, 1, 0], [0, 1, 0]]], float)
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    v, t, src = tessellate_masked(xyz, uv, path, cells_long=16)
    assert triangle_areas(v, t).sum() == pytest.approx(1.0, rel=0.1)
    assert v[:, 0].max() <= 1.0 + 2 / 16 + 1e-9  # nothing far into the transparent half
    assert set(src.tolist()) <= {0, 1}


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb", "dae"])
def test_mesh_file_round_trip(tmp_path, ext: str) -> None:
    if ext == "dae":
        pytest.importorskip("collada")
    toy = toy_plant()
    path = tmp_path / f"toy.{ext}"
    v = toy.vertices @ Y_UP_TO_Z_UP if ext == "glb" else toy.vertices  # glTF is Y-up
    trimesh.Trimesh(v, toy.triangles, process=False).export(path)
    mesh = load_mesh_file(path)
    assert len(mesh.triangles) == len(toy.triangles)
    assert mesh.area_m2 == pytest.approx(toy.area_m2, rel=1e-4)
    assert mesh.height_m == pytest.approx(toy.height_m, rel=1e-4)
    if ext in ("obj", "ply", "stl"):
        assert mesh.meta["units"].startswith("guessed: m ")


def test_mesh_file_mm_units(tmp_path) -> None:
    toy = toy_plant()
    path = tmp_path / "toy_mm.ply"
    trimesh.Trimesh(toy.vertices * 1000, toy.triangles, process=False).export(path)
    guessed = load_mesh_file(path)
    assert guessed.height_m == pytest.approx(toy.height_m, rel=1e-4)
    assert "guessed: mm" in guessed.meta["units"]
    given = load_mesh_file(path, units="mm")
    np.testing.assert_allclose(given.vertices, guessed.vertices)
    as_m = load_mesh_file(path, units="m")
    assert as_m.height_m == pytest.approx(1000 * toy.height_m, rel=1e-4)


def test_helios_obj_keeps_mask_and_organs(tmp_path) -> None:
    from sslnbv.world.helios import build_helios_plant, grow_helios_plant

    ctx, _, _ = grow_helios_plant("tomato", 20, 5)
    path = tmp_path / "helios.obj"
    ctx.writeOBJ(str(path))
    from_file = load_mesh_file(path)
    direct = build_helios_plant("d", "tomato", 20, 5, from_file.height_m)
    assert len(from_file.triangles) == len(direct.triangles)
    assert _leaf_area(from_file) == pytest.approx(_leaf_area(direct), rel=1e-3)
    assert {"leaf", "stem", "petiole"} <= {ORGANS[i] for i in np.unique(from_file.organ)}


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("missing.obj", None, "not found"),
        ("plant.xyz", b"1 2 3\n", "unsupported mesh file type"),
        ("broken.stl", b"\x00\x01garbage" * 7, "cannot read mesh file|no triangles"),
        ("empty.obj", b"# nothing\n", "no triangles"),
        ("points.ply", b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                       b"property float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n",
         "no triangles"),
    ],
)
def test_bad_mesh_files_raise_helpful_errors(tmp_path, name, content, match) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=match) as err:
        load_mesh_file(path)
    assert str(path) in str(err.value) or name in str(err.value)


def test_bad_units_are_rejected(tmp_path) -> None:
    path = tmp_path / "toy.stl"
    toy = toy_plant()
    trimesh.Trimesh(toy.vertices, toy.triangles, process=False).export(path)
    with pytest.raises(ValueError, match="units must be one of"):
        load_mesh_file(path, units="cm")


def test_helios_patch_is_split_and_masked(tmp_path) -> None:
    from PIL import Image
    from pyhelios import Context
    from pyhelios.types import vec2, vec3

    from sslnbv.world.helios import _triangle_arrays

    rgba = np.zeros((32, 64, 4), np.uint8)
    rgba[:, :32, 3] = 255  # left half opaque
    path = tmp_path / "half.png"
    Image.fromarray(rgba).save(path)
    ctx = Context()
    uuid = ctx.addPatchTextured(vec3(0, 0, 0), vec2(2, 1), str(path))
    xyz, uv, textures = _triangle_arrays(ctx, [uuid])
    assert xyz.shape == (2, 3, 3) and textures == [str(path)] * 2
    v, t, _ = tessellate_masked(xyz, uv, str(path), cells_long=16)
    assert triangle_areas(v, t).sum() == pytest.approx(1.0, rel=0.1)
    assert v[:, 0].max() < 0.2  # only the left half (x < 0) is left
