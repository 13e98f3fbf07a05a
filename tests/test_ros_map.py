from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from PIL import Image

from mpc4wis.errors import ConfigurationError
from mpc4wis.io.ros_map import FREE_VALUE, OCCUPIED_VALUE, load_ros_map, save_ros_map
from mpc4wis.planning.costmap import OccupancyGrid

BASE: dict[str, Any] = {
    "image": "map.pgm",
    "resolution": 0.5,
    "origin": [-1.0, 2.0, 0.0],
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
}


def write_map(folder: Path, pixels: np.ndarray, file: str = "map.pgm", **changes: Any) -> Path:
    """Write ``pixels`` (row 0 on top) to ``file`` and a YAML of BASE with ``changes``."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(folder / file)
    content = {**BASE, "image": file, **changes}
    content = {k: v for k, v in content.items() if v is not None}
    path = folder / "map.yaml"
    path.write_text(yaml.safe_dump(content), encoding="utf-8")
    return path


def free_image(height: int = 4, width: int = 6) -> np.ndarray:
    return np.full((height, width), 254, dtype=np.uint8)


# -- orientation and values ----------------------------------------------------------------
def test_image_row_0_is_the_top_of_the_map(tmp_path: Path) -> None:
    pixels = free_image()
    pixels[0, 4] = 0  # top row, fifth column: x in [1.0, 1.5], y in [3.5, 4.0]
    grid = load_ros_map(write_map(tmp_path, pixels))
    assert grid.shape == (4, 6)
    assert grid.resolution_m == 0.5
    np.testing.assert_array_equal(grid.origin_m, [-1.0, 2.0])
    assert grid.bounds_m == (-1.0, 2.0, 2.0, 4.0)
    assert grid.occupied_at(np.array([1.25, 3.75]))
    assert grid.occupied.sum() == 1
    # neither mirrored in y (bottom row) nor in x (second column)
    assert not grid.occupied_at(np.array([1.25, 2.25]))
    assert not grid.occupied_at(np.array([-0.25, 3.75]))


@pytest.mark.parametrize(
    ("value", "negate", "occupied"),
    [
        (254, 0, False),  # p = 0.004 < free_thresh
        (0, 0, True),  # p = 1 > occupied_thresh
        (205, 0, True),  # map_saver's unknown: p = 0.196, between the thresholds
        (150, 0, True),  # p = 0.41: unknown, occupied for the planner
        (210, 0, False),  # p = 0.176 < free_thresh
        (0, 1, False),  # negated: black is free
        (254, 1, True),
    ],
)
def test_occupancy_follows_map_server(
    tmp_path: Path, value: int, negate: int, occupied: bool
) -> None:
    pixels = free_image() if not negate else np.zeros((4, 6), dtype=np.uint8)
    pixels[1, 1] = value
    grid = load_ros_map(write_map(tmp_path, pixels, negate=negate))
    assert bool(grid.occupied[2, 1]) is occupied
    assert grid.occupied.sum() == int(occupied)


def test_scale_mode_reads_like_trinary(tmp_path: Path) -> None:
    pixels = free_image()
    pixels[0, 0], pixels[1, 1], pixels[2, 2] = 0, 150, 210
    trinary = load_ros_map(write_map(tmp_path, pixels, mode="trinary"))
    scale = load_ros_map(write_map(tmp_path, pixels, mode="scale"))
    np.testing.assert_array_equal(trinary.occupied, scale.occupied)
    assert trinary.occupied.sum() == 2


def test_colour_png_pixels_are_the_mean_of_their_channels(tmp_path: Path) -> None:
    rgb = np.full((4, 6, 3), 254, dtype=np.uint8)
    rgb[3, 0] = (255, 255, 0)  # mean 170: p = 0.33, unknown (luma 226 would read free)
    rgb[3, 5] = (255, 255, 220)  # mean 243: free
    grid = load_ros_map(write_map(tmp_path, rgb, file="map.png"))
    assert grid.occupied_at(np.array([-0.75, 2.25]))
    assert grid.occupied.sum() == 1


def test_an_absolute_image_path_is_used_as_is(tmp_path: Path) -> None:
    elsewhere = tmp_path / "images"
    elsewhere.mkdir()
    Image.fromarray(free_image()).save(elsewhere / "room.pgm")
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump({**BASE, "image": str(elsewhere / "room.pgm")}))
    assert load_ros_map(path).occupied.sum() == 0


# -- saving ----------------------------------------------------------------------------------
def test_save_and_load_round_trip(tmp_path: Path) -> None:
    grid = OccupancyGrid.from_rows(
        ["#######", "#..#..#", "#.....#", "##....#", "#######"], 0.1, (-2.0, 3.5)
    )
    image = save_ros_map(grid, tmp_path / "room.yaml")
    assert image == tmp_path / "room.pgm"
    assert image.read_bytes().startswith(b"P5")
    back = load_ros_map(tmp_path / "room.yaml")
    np.testing.assert_array_equal(back.occupied, grid.occupied)
    np.testing.assert_array_equal(back.origin_m, grid.origin_m)
    assert back.resolution_m == grid.resolution_m
    saved = yaml.safe_load((tmp_path / "room.yaml").read_text())
    assert saved["image"] == "room.pgm"
    assert saved["origin"] == [-2.0, 3.5, 0.0]
    with Image.open(image) as pgm:
        pixels = np.asarray(pgm)
    assert set(np.unique(pixels)) == {OCCUPIED_VALUE, FREE_VALUE}
    assert pixels[3, 1] == OCCUPIED_VALUE  # row "##....#" is the second from the bottom


def test_save_to_a_missing_folder_is_reported(tmp_path: Path) -> None:
    grid = OccupancyGrid.empty([0.0, 0.0, 1.0, 1.0], 0.1)
    with pytest.raises(ConfigurationError, match="cannot be written"):
        save_ros_map(grid, tmp_path / "no" / "map.yaml")


# -- errors ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "key", ["image", "resolution", "origin", "occupied_thresh", "free_thresh"]
)
def test_a_missing_key_is_named(tmp_path: Path, key: str) -> None:
    path = write_map(tmp_path, free_image(), **{key: None})
    with pytest.raises(ConfigurationError, match=rf"map\.yaml: {key}: missing; add `{key}: "):
        load_ros_map(path)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"occupied_thresh": 1.5}, r"occupied_thresh: must be <= 1.0, got 1.5"),
        ({"free_thresh": -0.1}, r"free_thresh: must be >= 0.0"),
        ({"free_thresh": 0.7}, r"free_thresh: must be below occupied_thresh \(0.65\), got 0.7"),
        ({"free_thresh": "low"}, r"free_thresh: expected a number, got 'low'"),
        ({"resolution": 0.0}, r"resolution: must be > 0.0"),
        ({"origin": [0.0, 0.0]}, r"origin\[2\]: missing"),
        ({"origin": [0.0, 0.0, 0.5]}, r"origin: a rotated map \(yaw 0.5 rad\) is not supported"),
        ({"mode": "raw"}, r"mode: raw mode .* use mode: trinary or scale"),
        ({"mode": "binary"}, r"mode: "),
        ({"negate": 2}, r"negate: "),
        ({"occupied_threshold": 0.6}, r"occupied_threshold: unknown key; did you mean"),
        ({"image": "nothing.pgm"}, r"image: no image file at .*nothing\.pgm"),
    ],
)
def test_bad_values_are_named(tmp_path: Path, changes: dict[str, Any], match: str) -> None:
    path = write_map(tmp_path, free_image(), **changes)
    with pytest.raises(ConfigurationError, match=match) as info:
        load_ros_map(path)
    assert str(info.value).startswith(f"ROS map file {path}: ")


def test_an_image_that_is_not_an_image_is_reported(tmp_path: Path) -> None:
    path = write_map(tmp_path, free_image())
    (tmp_path / "map.pgm").write_text("not an image")
    with pytest.raises(ConfigurationError, match=r"image: .*map\.pgm cannot be read as an image"):
        load_ros_map(path)


def test_a_16_bit_image_is_refused_with_the_fix(tmp_path: Path) -> None:
    path = write_map(tmp_path, free_image())
    Image.fromarray(np.full((4, 6), 60000, dtype=np.uint16)).save(tmp_path / "map.png")
    path.write_text(yaml.safe_dump({**BASE, "image": "map.png"}))
    with pytest.raises(ConfigurationError, match=r"pixel mode 'I;16'; save it as an 8-bit"):
        load_ros_map(path)


def test_a_tiny_image_is_refused_by_the_grid(tmp_path: Path) -> None:
    path = write_map(tmp_path, free_image(1, 6))
    with pytest.raises(ConfigurationError, match=r"image: .*at least 2 x 2 cells"):
        load_ros_map(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("image: [unclosed", "not valid YAML"),
        ("- just\n- a list\n", "expected a mapping of keys"),
    ],
)
def test_a_broken_yaml_file_is_reported(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(ConfigurationError, match=match):
        load_ros_map(path)


def test_a_missing_yaml_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match=r"nothing\.yaml: cannot be read"):
        load_ros_map(tmp_path / "nothing.yaml")
