"""Tests of the map bank, random fair maps, the text format, the disk cache and grid BFS."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrlctf.game import maps
from hrlctf.game.config import ConfigError, MapConfig
from hrlctf.game.maps import (
    MapBank,
    MapError,
    cache_path,
    check_map,
    default_territory,
    format_map,
    generate_bank,
    generate_map,
    load_bank,
    map_stats,
    parse_map,
    read_map_file,
    shipped_maps,
)
from hrlctf.game.paths import bfs_distances, distance_field, label_components

PROP = settings(derandomize=True, deadline=None, max_examples=100)


def image(a: np.ndarray, sym: str) -> np.ndarray:
    return a[..., ::-1, ::-1] if sym == "rotate" else a[..., :, ::-1]


def image_rc(r: int, c: int, h: int, w: int, sym: str) -> tuple[int, int]:
    return (h - 1 - r, w - 1 - c) if sym == "rotate" else (r, w - 1 - c)


def assert_fair(bank: MapBank, i: int, min_spawn: int = 1) -> None:
    """Independent re-check of the map rules (not using check_map)."""
    obs, terr, flags, spawn, sym = (
        bank.obstacles[i],
        bank.territory[i],
        bank.flags[i],
        bank.spawn[i],
        bank.symmetry,
    )
    h, w = obs.shape
    free = obs == 0
    for t in (0, 1):
        r, c = flags[t]
        assert free[r, c] and terr[r, c] == t
    d_from = [distance_field(free, tuple(flags[t])) for t in (0, 1)]
    assert d_from[0][tuple(flags[1])] > 0
    for t in (0, 1):
        s = spawn[t] == 1
        assert s.sum() >= min_spawn
        assert np.all(free[s]) and np.all(terr[s] == t)
        assert not s[tuple(flags[0])] and not s[tuple(flags[1])]
        assert np.all(d_from[1 - t][s] >= 0), "a spawn cell cannot reach the enemy flag"
    if sym != "none":
        assert np.array_equal(image(obs, sym), obs)
        swapped = np.where(terr == 2, 2, 1 - terr)
        assert np.array_equal(image(terr, sym), swapped)
        assert tuple(flags[1]) == image_rc(int(flags[0, 0]), int(flags[0, 1]), h, w, sym)
        assert np.array_equal(image(spawn[0], sym), spawn[1])
    check_map(bank, i, min_spawn)


# --------------------------------------------------------------------------------------------
# paths


def test_bfs_hand_computed() -> None:
    free = np.array([[1, 1, 0], [0, 1, 0], [1, 1, 1]], dtype=np.uint8)
    dist = np.full((3, 3), 99, dtype=np.int32)  # garbage is overwritten
    queue = np.zeros(9, dtype=np.int32)
    bfs_distances(free, 0, 0, dist, queue)
    assert dist.tolist() == [[0, 1, -1], [-1, 2, -1], [4, 3, 4]]
    # the start counts even on an obstacle
    bfs_distances(free, 0, 2, dist, queue)
    assert dist.tolist() == [[2, 1, 0], [-1, 2, -1], [4, 3, 4]]
    # a start outside the grid reaches nothing
    bfs_distances(free, 5, 0, dist, queue)
    assert (dist == -1).all()
    assert distance_field(free.astype(bool), (2, 2)).tolist() == [[4, 3, -1], [-1, 2, -1], [2, 1, 0]]


def test_label_components() -> None:
    free = np.array([[1, 0, 1], [1, 0, 1], [0, 1, 0]], dtype=np.uint8)
    labels = np.zeros((3, 3), dtype=np.int32)
    queue = np.zeros(9, dtype=np.int32)
    sizes = np.zeros(9, dtype=np.int32)
    n = label_components(free, labels, queue, sizes)
    assert n == 3
    assert labels.tolist() == [[0, -1, 1], [0, -1, 1], [-1, 2, -1]]
    assert sizes[:3].tolist() == [2, 2, 1]


# --------------------------------------------------------------------------------------------
# territory rule


@pytest.mark.parametrize("sym", ["rotate", "mirror"])
@pytest.mark.parametrize("h", [5, 6, 7])
@pytest.mark.parametrize("w", [5, 6, 7])
def test_default_territory_is_symmetric(sym: str, h: int, w: int) -> None:
    terr = default_territory(h, w, sym)
    swapped = np.where(terr == 2, 2, 1 - terr)
    assert np.array_equal(image(terr, sym), swapped)
    assert (terr[:, : w // 2] == 0).all() and (terr[:, w - w // 2 :] == 1).all()
    # neutral exactly on the cells the symmetry maps onto themselves
    fixed = np.zeros((h, w), dtype=bool)
    for r in range(h):
        for c in range(w):
            fixed[r, c] = image_rc(r, c, h, w, sym) == (r, c)
    assert np.array_equal(terr == 2, fixed)
    assert (terr == 0).sum() == (terr == 1).sum()


# --------------------------------------------------------------------------------------------
# random generation


@PROP
@given(
    h=st.integers(5, 30),
    w=st.integers(5, 30),
    density=st.floats(0.0, 0.3),
    sym=st.sampled_from(["rotate", "mirror"]),
    seed=st.integers(0, 2**32),
)
def test_generated_maps_are_fair(h: int, w: int, density: float, sym: str, seed: int) -> None:
    cfg = MapConfig(height=h, width=w, symmetry=sym, obstacle_density=density)
    bank = generate_map(cfg, seed)
    assert len(bank) == 1 and bank.names == (f"random-{seed}",) and bank.symmetry == sym
    assert bank.obstacles.shape == (1, h, w) and bank.obstacles.dtype == np.uint8
    assert bank.territory.dtype == np.int8 and bank.flags.dtype == np.int16 and bank.spawn.dtype == np.uint8
    assert_fair(bank, 0)
    # no walled-off pockets: every free cell reaches the blue flag, and the spawn zone is all of them
    obs, terr, flags = bank.obstacles[0], bank.territory[0], bank.flags[0]
    d = distance_field(obs == 0, tuple(flags[0]))
    assert np.all(d[obs == 0] >= 0)
    for t in (0, 1):
        expect = (obs == 0) & (terr == t)
        expect[tuple(flags[t])] = False
        assert np.array_equal(bank.spawn[0, t] == 1, expect)
    # cover near the target (granularity: two cells per symmetric pair)
    n = h * w
    assert abs(obs.mean() - density) <= 0.02 + 3.0 / n
    # deterministic from (cfg, seed)
    assert generate_map(cfg, seed) == bank


@PROP
@given(
    h=st.integers(5, 30),
    w=st.integers(5, 30),
    sym=st.sampled_from(["rotate", "mirror"]),
    seed=st.integers(0, 2**32),
)
def test_round_trip_random(h: int, w: int, sym: str, seed: int) -> None:
    bank = generate_map(MapConfig(height=h, width=w, symmetry=sym, obstacle_density=0.2), seed)
    text = format_map(bank, 0)
    assert "b" not in text.split("size:")[1] and "territory:" not in text  # default spawn/territory omitted
    assert parse_map(text) == bank


@pytest.mark.parametrize("density", [0.0, 0.05, 0.15, 0.3, 0.5])
def test_density_near_target_20x20(density: float) -> None:
    bank = generate_bank(MapConfig(obstacle_density=density, bank_size=100, bank_seed=7))
    cover = bank.obstacles.reshape(len(bank), -1).mean(axis=1)
    assert np.all(np.abs(cover - density) <= 0.03)
    assert abs(cover.mean() - density) <= 0.01


def test_bank_prefix_and_determinism() -> None:
    cfg = MapConfig(height=11, width=13, bank_size=5, bank_seed=42)
    small = generate_bank(cfg)
    big = generate_bank(MapConfig(height=11, width=13, bank_size=9, bank_seed=42))
    assert small == big.subset(range(5))
    assert small == generate_bank(cfg)
    assert small.names == tuple(f"random-42-{i}" for i in range(5))
    other = generate_bank(MapConfig(height=11, width=13, bank_size=5, bank_seed=43))
    assert not np.array_equal(other.obstacles, small.obstacles)
    # maps within a bank differ
    assert len({small.obstacles[i].tobytes() for i in range(5)}) == 5


def test_full_default_bank_is_fair() -> None:
    bank = generate_bank(MapConfig(bank_size=2000))
    assert len(bank) == 2000
    s = map_stats(bank)
    assert s["free_diff_max"] == 0.0 and s["flags_disconnected"] == 0 and s["spawn_distance_diff_max"] == 0.0
    assert abs(s["cover_mean"] - 0.15) < 0.01 and s["cover_max"] - s["cover_min"] <= 0.06
    for i in range(0, 2000, 97):
        assert_fair(bank, i)


def test_min_spawn_honoured() -> None:
    cfg = MapConfig(height=9, width=9, obstacle_density=0.3, bank_size=30)
    bank = generate_bank(cfg, min_spawn=20)
    assert bank.spawn.sum(axis=(2, 3)).min() >= 20
    for i in range(len(bank)):
        assert_fair(bank, i, min_spawn=20)


@pytest.mark.parametrize(
    ("cfg", "min_spawn", "match"),
    [
        (MapConfig(height=20, width=20), 200, "min_spawn=200 is impossible"),
        (MapConfig(height=5, width=5), 13, "at most 11 spawn cells"),
        (MapConfig(height=5, width=5, obstacle_density=0.6), 6, "impossible with map.obstacle_density=0.6"),
        (MapConfig(height=20, width=20), -1, "min_spawn"),
    ],
)
def test_impossible_requests_fail_before_sampling(
    monkeypatch: pytest.MonkeyPatch, cfg: MapConfig, min_spawn: int, match: str
) -> None:
    def no_sampling(*args: object) -> int:
        raise AssertionError("sampled an impossible request")

    monkeypatch.setattr(maps.generate, "_sample_layout", no_sampling)
    with pytest.raises(MapError, match=match):
        generate_map(cfg, 0, min_spawn=min_spawn)
    with pytest.raises(MapError, match=match):
        generate_bank(cfg, min_spawn=min_spawn)
    with pytest.raises(MapError, match=match):
        load_bank(cfg, min_spawn=min_spawn, use_cache=False)


def test_failed_sampling_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def always_fails(*args: object) -> int:
        calls.append(1)
        return maps._LOW_COVER

    monkeypatch.setattr(maps.generate, "_sample_layout", always_fails)
    with pytest.raises(MapError, match=r"obstacle_density=0.15 .* 20x20 rotate map after 50 tries"):
        generate_map(MapConfig(), 3)
    assert len(calls) == maps.MAX_TRIES


def test_bad_arguments() -> None:
    with pytest.raises(MapError, match="seed"):
        generate_map(MapConfig(), -1)
    with pytest.raises(ConfigError, match="map.height"):
        generate_map(MapConfig(height=3), 0)


# --------------------------------------------------------------------------------------------
# the bank container


def test_subset_concat_eq() -> None:
    a = generate_bank(MapConfig(height=8, width=8, bank_size=4))
    b = generate_bank(MapConfig(height=8, width=8, bank_size=3, bank_seed=1, symmetry="mirror"))
    assert len(a.subset(2)) == 1 and a.subset([2]) == a.subset(2)
    assert a.subset(slice(1, 3)) == a.subset([1, 2])
    assert a.subset(np.array([True, False, True, False])).names == (a.names[0], a.names[2])
    c = MapBank.concat([a, b])
    assert len(c) == 7 and c.symmetry == "none" and c.names == a.names + b.names
    assert c.subset(range(4)).obstacles.tolist() == a.obstacles.tolist()
    assert MapBank.concat([a, a.subset([0])]).symmetry == "rotate"
    assert a != b and a == a.subset(range(4))
    with pytest.raises(MapError, match="different sizes"):
        MapBank.concat([a, generate_map(MapConfig(height=9, width=8), 0)])
    with pytest.raises(MapError, match="out of range"):
        a.subset([4])
    with pytest.raises(MapError, match="shape"):
        MapBank(a.obstacles, a.territory[:2], a.flags, a.spawn, a.names, a.symmetry)


def test_map_stats_keys() -> None:
    s = map_stats(generate_bank(MapConfig(height=10, width=10, bank_size=20)))
    for k in (
        "cover_mean",
        "cover_min",
        "cover_max",
        "free_diff_mean",
        "free_diff_max",
        "flag_distance_mean",
    ):
        assert isinstance(s[k], float)
    assert s["n_maps"] == 20 and s["spawn_min"] >= 1


# --------------------------------------------------------------------------------------------
# text format

GOOD = """\
; a comment line
symmetry: mirror   ; trailing comment
size: 3x6
......
B.##.R
......
"""


def test_parse_good_and_defaults() -> None:
    bank = parse_map(GOOD, name="good")
    assert bank.names == ("good",) and bank.symmetry == "mirror"
    assert bank.flags[0].tolist() == [[1, 0], [1, 5]]
    assert bank.obstacles[0].tolist() == [[0] * 6, [0, 0, 1, 1, 0, 0], [0] * 6]
    assert bank.territory[0].tolist() == [[0, 0, 0, 1, 1, 1]] * 3
    assert bank.spawn[0, 0].sum() == 7 and bank.spawn[0, 1].sum() == 7
    assert parse_map(format_map(bank)) == bank


def test_symmetry_autodetect_and_none() -> None:
    rot = "B....\n..#..\n....R\n"
    assert parse_map(rot).symmetry == "rotate"
    assert parse_map(GOOD.replace("symmetry: mirror", "")).symmetry == "rotate"  # both fit: rotate first
    assert parse_map("B.##.R\n#....#\n").symmetry == "mirror"
    asym = "B.#...\n.....R\n......\n"
    with pytest.raises(MapError, match="neither rotate- nor mirror-symmetric.*symmetry: none"):
        parse_map(asym, name="asym")
    bank = parse_map("symmetry: none\n" + asym)
    assert bank.symmetry == "none"
    check_map(bank, 0)
    assert parse_map(format_map(bank)) == bank


def test_explicit_spawn_and_territory_round_trip() -> None:
    text = (
        "symmetry: mirror\nname: neutral-middle\nbb..rr\nB....R\n......\nterritory:\nbbnnrr\nbbnnrr\nbbnnrr\n"
    )
    bank = parse_map(text)
    assert bank.names == ("neutral-middle",)
    assert bank.territory[0, :, 2:4].tolist() == [[2, 2]] * 3
    assert bank.spawn[0, 0].sum() == 2 and bank.spawn[0, 1, 0].tolist() == [0, 0, 0, 0, 1, 1]
    out = format_map(bank)
    assert "territory:" in out and "bb..rr" in out
    assert parse_map(out) == bank


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("B.x.R\n", r"<string> line 1 col 3: unknown character 'x'; allowed: # \. B R b r"),
        ("  B.x.R\n", r"line 1 col 5: unknown character 'x'"),
        ("B....\n....\n....R\n", r"line 2: row has 4 cells but the first row \(line 1\) has 5"),
        (".....\n.....\n....R\n", r"no blue flag 'B'"),
        ("B...R\n.....\nB...R\n", r"line 3 col 1: a second blue flag 'B' \(the first is at line 1 col 1\)"),
        ("size: 5x5\nB...R\n", r"line 1: size: 5x5 declared but the grid is 1x5"),
        ("size: big\nB...R\n", r"line 1: size: 'big' is not allowed; expected HEIGHTxWIDTH"),
        (
            "symmetry: diagonal\nB...R\n",
            r"line 1: symmetry: 'diagonal' is not allowed; expected rotate, mirror",
        ),
        ("colour: blue\nB...R\n", r"line 1: unknown header 'colour'; allowed: name, symmetry, size"),
        ("B...R\nsymmetry: rotate\n", r"line 2: header line 'symmetry:' must come before the grid"),
        ("B...R\n\n.....\n", r"line 3: grid rows after a blank line"),
        ("; only a comment\n", r"no map grid found"),
        (
            "symmetry: rotate\nB#...\n....R\n",
            r"not rotate-symmetric: line 2 col 2 is an obstacle but its rotate image "
            r"line 3 col 4 is free",
        ),
        (
            "symmetry: mirror\n.B...\n....R\n",
            r"not mirror-symmetric: the red flag at line 3 col 5 is not the mirror "
            r"image of the blue flag at line 2 col 2 \(expected line 2 col 4\)",
        ),
        ("symmetry: mirror\n..#..\nB.#.R\n..#..\n", r"flags are not connected: the red flag at line 3 col 5"),
        ("symmetry: none\nR...B\n", r"the blue flag at line 2 col 5 is in red territory"),
        (
            "symmetry: mirror\nb#..#r\n##..##\nB....R\n",
            r"blue spawn cell at line 2 col 1 cannot reach the red flag",
        ),
        ("symmetry: mirror\n.r..b.\nB....R\n", r"blue spawn cell at line 2 col 5 is not in blue territory"),
        ("b...\nB..R\n", r"has 'b' spawn cells but no 'r' ones"),
        ("B...R\nterritory:\nbbxrr\n", r"line 3 col 3: unknown territory character 'x'; allowed: b r n"),
        ("B...R\nterritory:\nbbnr\n", r"line 3: territory row has 4 cells but the grid has 5 columns"),
        ("B...R\n.....\nterritory:\nbbnrr\n", r"line 3: the territory block has 1 rows but the grid has 2"),
        ("territory:\nB...R\n", r"line 1: the 'territory:' block must come after the grid"),
    ],
)
def test_parse_errors(text: str, match: str) -> None:
    with pytest.raises(MapError, match=match):
        parse_map(text)


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    p = tmp_path / "x.txt"
    p.write_text("symmetry: rotate\n\nB....\n..q..\n....R\n")
    with pytest.raises(MapError, match=re.escape(f"{p} line 4 col 3: unknown character 'q'")):
        read_map_file(p)
    with pytest.raises(MapError, match="does not exist"):
        read_map_file(tmp_path / "missing.txt")
    p.write_text("B...R\n")
    assert read_map_file(p).names == ("x",)


def test_format_rejects_unwritable_name() -> None:
    bank = parse_map(GOOD, name="bad;name")
    with pytest.raises(MapError, match="cannot be written"):
        format_map(bank)


# --------------------------------------------------------------------------------------------
# shipped maps and load_bank from files


def test_shipped_maps_load_and_pass() -> None:
    shipped = shipped_maps()
    assert {"arena", "corridors", "tiny"} <= set(shipped)
    expect = {"arena": ("rotate", 20, 20), "corridors": ("mirror", 20, 20), "tiny": ("rotate", 7, 7)}
    for name, path in shipped.items():
        bank = read_map_file(path)
        assert bank.names == (name,)
        if name in expect:
            assert (bank.symmetry, bank.height, bank.width) == expect[name]
        check_map(bank, 0, min_spawn=4)
        assert_fair(bank, 0, min_spawn=4)
        assert parse_map(format_map(bank)) == bank


def test_load_bank_from_files(tmp_path: Path) -> None:
    bank = load_bank(MapConfig(files=("arena", "corridors.txt", str(shipped_maps()["fortress"]))))
    assert bank.names == ("arena", "corridors", "fortress") and bank.symmetry == "none"
    assert load_bank(MapConfig(height=7, width=7, files=("tiny",))).symmetry == "rotate"
    with pytest.raises(MapError, match=r"tiny.txt: the map is 7x7 but map.height x map.width is 20x20"):
        load_bank(MapConfig(files=("tiny",)))
    with pytest.raises(
        MapError, match=r"fortress.txt: map 'fortress': blue has 8 spawn cells, fewer than min_spawn=9"
    ):
        load_bank(MapConfig(files=("fortress",)), min_spawn=9)
    with pytest.raises(MapError, match="does not exist; give a path or a shipped map: arena"):
        load_bank(MapConfig(files=("nowhere",)))


# --------------------------------------------------------------------------------------------
# disk cache


def test_cache_round_trip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = MapConfig(height=9, width=10, bank_size=12, bank_seed=5, cache_dir=str(tmp_path))
    path = cache_path(cfg)
    assert path.parent == tmp_path and not path.exists()
    bank = load_bank(cfg)
    assert path.exists() and bank == generate_bank(cfg)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp files left behind

    def no_generation(*args: object, **kwargs: object) -> MapBank:
        raise AssertionError("regenerated although the cache is valid")

    monkeypatch.setattr(maps, "generate_bank", no_generation)
    assert load_bank(cfg) == bank


def test_cache_key_depends_on_inputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = MapConfig(cache_dir=str(tmp_path))
    base = cache_path(cfg)
    assert cache_path(cfg, min_spawn=2) != base
    assert cache_path(MapConfig(cache_dir=str(tmp_path), obstacle_density=0.2)) != base
    assert cache_path(MapConfig(cache_dir=str(tmp_path), bank_seed=1)) != base
    assert cache_path(MapConfig(cache_dir=str(tmp_path), files=())) == base
    monkeypatch.setattr(maps, "GENERATOR_VERSION", maps.GENERATOR_VERSION + 1)
    assert cache_path(cfg) != base
    monkeypatch.setenv("HRLCTF_CACHE", str(tmp_path / "env"))
    assert cache_path(MapConfig()).parent == tmp_path / "env"


@pytest.mark.parametrize("damage", ["garbage", "truncated", "tampered"])
def test_corrupt_cache_is_regenerated(tmp_path: Path, damage: str) -> None:
    cfg = MapConfig(height=8, width=8, bank_size=6, cache_dir=str(tmp_path))
    good = load_bank(cfg)
    path = cache_path(cfg)
    raw = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not an npz file")
    elif damage == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    else:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["obstacles"] = 1 - arrays["obstacles"]
        np.savez(path, **arrays)
    with pytest.warns(UserWarning, match="unreadable"):
        again = load_bank(cfg)
    assert again == good
    assert maps._load_cache(path, maps._cache_key(cfg, 1), cfg) == good  # rewritten, valid again


def test_docstring_example_parses() -> None:
    doc = maps.__doc__
    block = doc.split("for example::", 1)[1].split("\n* ", 1)[0]
    text = "\n".join(line[4:] for line in block.splitlines())
    bank = parse_map(text, name="tiny")
    assert bank.symmetry == "rotate" and (bank.height, bank.width) == (7, 7)
    shipped = read_map_file(shipped_maps()["tiny"])
    assert np.array_equal(bank.obstacles, shipped.obstacles) and np.array_equal(bank.flags, shipped.flags)
