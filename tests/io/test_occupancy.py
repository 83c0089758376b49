"""map_server occupancy maps: PGM + YAML written and read back as map_server reads them, and
every malformed file refused with a message naming the file and the key; path CSVs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from agrivision.errors import DataFormatError
from agrivision.io.occupancy import read_occupancy_map, read_pgm, write_occupancy_map
from agrivision.io.paths import read_path_csv, write_path_csv

GOOD_YAML = ("image: map.pgm\nresolution: 0.05\norigin: [-1.5, 2.0, 0.0]\nnegate: 0\n"
             "occupied_thresh: 0.65\nfree_thresh: 0.196\n")


def _pgm(path: Path, image: np.ndarray, comment: bool = True) -> None:
    header = b"P5\n" + (b"# CREATOR: map_saver.cpp 0.050 m/pix\n" if comment else b"")
    header += f"{image.shape[1]} {image.shape[0]}\n255\n".encode()
    path.write_bytes(header + image.astype(np.uint8).tobytes())


def test_write_read_round_trip(tmp_path):
    image = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    out = write_occupancy_map(tmp_path / "maps" / "aisle.yaml", image, 0.2, (-1.0, 2.5, 0.0))
    assert out == tmp_path / "maps" / "aisle.yaml"
    raw = (tmp_path / "maps" / "aisle.pgm").read_bytes()
    assert raw.startswith(b"P5\n") and b"\n4 3\n255\n" in raw and raw.endswith(image.tobytes())
    doc = yaml.safe_load(out.read_text())
    assert doc == {"image": "aisle.pgm", "mode": "scale", "resolution": 0.2, "origin": [-1.0, 2.5, 0.0],
                   "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}
    back = read_occupancy_map(out)
    np.testing.assert_array_equal(back.image, image)
    np.testing.assert_array_equal(back.rows_y_up[0], image[2])  # the PGM's last row is the lowest y
    assert (back.resolution_m, back.origin, back.mode, back.negate) == (0.2, (-1.0, 2.5, 0.0), "scale", 0)
    assert (back.occupied_thresh, back.free_thresh) == (0.65, 0.196)
    assert back.image_path == tmp_path / "maps" / "aisle.pgm"
    assert sorted(f.name for f in (tmp_path / "maps").iterdir()) == ["aisle.pgm", "aisle.yaml"]  # no temp files


def test_tiny_resolution_stays_a_yaml_float(tmp_path):
    # repr(1e-05) is "1e-05", which PyYAML would read as a string.
    write_occupancy_map(tmp_path / "m.yaml", np.zeros((1, 1), np.uint8), 1e-5, (0, 0, 0))
    assert yaml.safe_load((tmp_path / "m.yaml").read_text())["resolution"] == 1e-5


def test_map_saver_file_reads_as_map_server_would(tmp_path):
    # Free 254, occupied 0, unknown 205 (map_saver's levels); mode absent = trinary.
    image = np.array([[254, 0, 205], [152, 100, 90]], np.uint8)
    _pgm(tmp_path / "map.pgm", image)
    (tmp_path / "map.yaml").write_text(GOOD_YAML)
    occ = read_occupancy_map(tmp_path / "map.yaml")
    assert occ.mode == "trinary" and occ.origin == (-1.5, 2.0, 0.0) and occ.resolution_m == 0.05
    np.testing.assert_array_equal(occ.map_server_values(), [[0, 100, -1], [-1, -1, -1]])
    # Scale mode: 1 + 98 (p - 0.196) / 0.454, truncated; 205 is ~1 % there, not unknown.
    values = dataclasses.replace(occ, mode="scale").map_server_values()
    np.testing.assert_array_equal(values, [[0, 100, 1], [45, 89, 98]])
    np.testing.assert_array_equal(occ.map_server_values(y_up=True)[0], [-1, -1, -1])


def test_negate_and_ascii_pgm_with_maxval(tmp_path):
    # P2 with maxval 15: scaled to 0 .. 255; negate: black is free.
    (tmp_path / "a.pgm").write_text("P2\n# comment\n3 1\n15\n0 15 7\n")
    np.testing.assert_array_equal(read_pgm(tmp_path / "a.pgm"), [[0, 255, 119]])
    (tmp_path / "a.yaml").write_text(GOOD_YAML.replace("map.pgm", str(tmp_path / "a.pgm"))
                                     .replace("negate: 0", "negate: 1"))
    occ = read_occupancy_map(tmp_path / "a.yaml")
    np.testing.assert_array_equal(occ.map_server_values(), [[0, 100, -1]])


@pytest.mark.parametrize(("edit", "match"), [
    (lambda t: t.replace("resolution: 0.05\n", ""), r"map\.yaml: resolution: missing"),
    (lambda t: t.replace("origin: [-1.5, 2.0, 0.0]\n", ""), r"map\.yaml: origin: missing"),
    (lambda t: t.replace("0.05", "-0.05"), r"map\.yaml: resolution: expected > 0"),
    (lambda t: t.replace("0.05", "fine"), r"map\.yaml: resolution: expected a number"),
    (lambda t: t.replace("[-1.5, 2.0, 0.0]", "[-1.5, 2.0]"), r"map\.yaml: origin: expected \[x, y, yaw\]"),
    (lambda t: t.replace("[-1.5, 2.0, 0.0]", "[-1.5, .nan, 0.0]"), r"map\.yaml: origin: expected a finite"),
    (lambda t: t.replace("free_thresh: 0.196", "free_thresh: 0.7"), r"map\.yaml: free_thresh: expected 0 <="),
    (lambda t: t.replace("occupied_thresh: 0.65", "occupied_thresh: 1.5"), r"map\.yaml: occupied_thresh"),
    (lambda t: t.replace("negate: 0", "negate: 2"), r"map\.yaml: negate: expected 0 or 1"),
    (lambda t: t.replace("negate: 0", "negate: true"), r"map\.yaml: negate: expected 0 or 1"),
    (lambda t: t + "mode: fancy\n", r"map\.yaml: mode: expected one of trinary, scale, raw"),
    (lambda t: t.replace("image: map.pgm", "image: [1]"), r"map\.yaml: image: expected a file name"),
    (lambda t: "- just\n- a list\n", r"map\.yaml: expected a mapping"),
    (lambda t: "image: [unclosed\n", r"map\.yaml: malformed YAML"),
    (lambda t: t.replace("map.pgm", "gone.pgm"), r"map\.yaml: image .*gone\.pgm: image file not found"),
])
def test_bad_yaml_is_refused(tmp_path, edit, match):
    _pgm(tmp_path / "map.pgm", np.full((2, 2), 254, np.uint8))
    (tmp_path / "map.yaml").write_text(edit(GOOD_YAML))
    with pytest.raises(DataFormatError, match=match) as info:
        read_occupancy_map(tmp_path / "map.yaml")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("data", "match"), [
    (b"P5\n2 2\n255\n\x00\x01\x02", r"truncated PGM \(3 of 4 bytes\)"),
    (b"P6\n2 2\n255\n" + bytes(12), r"not a PGM"),
    (b"P5\n2 2\n65535\n" + bytes(8), r"PGM maxval 65535"),
    (b"P5\n2 x\n255\n" + bytes(4), r"malformed PGM header"),
    (b"P2\n2 1\n10\n3 11\n", r"PGM value 11 above maxval 10"),
])
def test_corrupt_pgm_is_refused(tmp_path, data, match):
    (tmp_path / "map.pgm").write_bytes(data)
    (tmp_path / "map.yaml").write_text(GOOD_YAML)
    with pytest.raises(DataFormatError, match=r"map\.yaml: image .*map\.pgm: " + match):
        read_occupancy_map(tmp_path / "map.yaml")


def test_missing_yaml_and_bad_writes(tmp_path):
    with pytest.raises(DataFormatError, match=r"nope\.yaml: map YAML not found"):
        read_occupancy_map(tmp_path / "nope.yaml")
    with pytest.raises(DataFormatError, match=r"image: expected a non-empty \(H, W\) uint8"):
        write_occupancy_map(tmp_path / "m.yaml", np.zeros((2, 2)), 0.2, (0, 0, 0))
    with pytest.raises(DataFormatError, match="resolution: expected > 0"):
        write_occupancy_map(tmp_path / "m.yaml", np.zeros((2, 2), np.uint8), 0.0, (0, 0, 0))
    with pytest.raises(DataFormatError, match="origin"):
        write_occupancy_map(tmp_path / "m.yaml", np.zeros((2, 2), np.uint8), 0.2, (0, 0))
    assert not any(tmp_path.iterdir())  # nothing half-written


def test_path_csv_round_trip(tmp_path):
    xy = np.array([[0.1, 0.5], [0.3, 0.7], [1.0 / 3.0, -2.0]])
    write_path_csv(tmp_path / "path.csv", SimpleNamespace(xy=xy))  # anything with .xy, or an array
    assert (tmp_path / "path.csv").read_text().splitlines()[:2] == ["x_m,y_m", "0.1,0.5"]
    np.testing.assert_array_equal(read_path_csv(tmp_path / "path.csv"), xy)
    write_path_csv(tmp_path / "empty.csv", np.zeros((0, 2)))
    assert read_path_csv(tmp_path / "empty.csv").shape == (0, 2)
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    with pytest.raises(DataFormatError, match=r"bad\.csv: header: expected x_m,y_m"):
        read_path_csv(tmp_path / "bad.csv")
    with pytest.raises(DataFormatError, match=r"expected \(N, 2\)"):
        write_path_csv(tmp_path / "p.csv", np.zeros(3))
