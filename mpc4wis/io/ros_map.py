"""ROS ``map_server`` maps: a YAML file and its PGM/PNG image, to and from an occupancy grid.

The YAML file is the one ``map_server`` (ROS 1) and ``nav2_map_server`` (ROS 2) read::

    image: mymap.pgm          # relative to the YAML file (or absolute)
    resolution: 0.05          # metres per pixel
    origin: [-10.0, -5.0, 0.0]  # x, y of the lower-left pixel's corner [m], yaw [rad]
    negate: 0                 # optional; 1: white is occupied
    occupied_thresh: 0.65
    free_thresh: 0.196
    mode: trinary             # optional; trinary (default) or scale

A pixel of value ``v`` (the mean of its colour channels, 0..255) has the occupancy
probability ``p = (255 - v) / 255`` (``v / 255`` with ``negate: 1``), as ``map_server``
computes it. The pixel is occupied when ``p > occupied_thresh`` and free when
``p < free_thresh``; a pixel in between is *unknown* to ``map_server``, and it is occupied
here: the occupancy grid has no unknown state, and a planner must not drive into space
nobody has seen. For the same reason ``scale`` mode reads like ``trinary`` (its scaled
values between the thresholds are neither free nor certain). ``raw`` mode (the values as
costs) is refused, as is a rotated map (a non-zero origin yaw).

Image row 0 is the top of the map (the largest y); the grid's row 0 is its bottom, so the
rows are flipped on reading and on writing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.planning.costmap import MAX_GRID_CELLS, OccupancyGrid
from mpc4wis.schema import Document, RosMapFile, validate

__all__ = ["FREE_VALUE", "OCCUPIED_VALUE", "load_ros_map", "save_ros_map"]

_KIND = "ROS map file"
#: The pixel values :func:`save_ros_map` writes (those of ROS's ``map_saver``).
FREE_VALUE = 254
OCCUPIED_VALUE = 0
#: The thresholds :func:`save_ros_map` writes (those of ROS's ``map_saver``).
_SAVED_OCCUPIED_THRESH = 0.65
_SAVED_FREE_THRESH = 0.196
#: Image modes read directly as grey levels, and those averaged over their colour channels.
_GREY_MODES = ("L",)
_COLOUR_MODES = ("1", "P", "LA", "PA", "RGB", "RGBA", "RGBX")


def load_ros_map(path: str | Path) -> OccupancyGrid:
    """Read a ROS ``map_server`` map (YAML and image) as an occupancy grid.

    Parameters
    ----------
    path
        The map's YAML file; its ``image`` is relative to the file's folder.

    Returns
    -------
    OccupancyGrid
        Occupied where the image is occupied or unknown (see the module docstring), with
        the YAML's resolution and origin.

    Raises
    ------
    ConfigurationError
        For a missing or unreadable YAML or image file, a missing or wrong key, thresholds
        out of order, ``mode: raw``, a rotated origin or an image of too many pixels; the
        message names the file and the key.
    """
    doc = _read_yaml(Path(path))
    spec = validate(RosMapFile, doc)
    if spec.mode == "raw":
        raise doc.error(
            ("mode",),
            "raw mode (pixel values as costs) is not supported; use mode: trinary or scale",
        )
    if not spec.free_thresh < spec.occupied_thresh:
        raise doc.error(
            ("free_thresh",),
            f"must be below occupied_thresh ({spec.occupied_thresh}), got {spec.free_thresh}; "
            "e.g. free_thresh: 0.196 and occupied_thresh: 0.65",
        )
    x0, y0, yaw = spec.origin
    if abs(yaw) > 1e-9:
        raise doc.error(
            ("origin",),
            f"a rotated map (yaw {yaw} rad) is not supported; rotate the image so that its "
            "axes are the world's and write origin: [x, y, 0.0]",
        )
    image_path = Path(doc.source).parent / spec.image
    value = _read_image(doc, image_path)
    p = value / 255.0 if spec.negate else (255.0 - value) / 255.0
    free = p < spec.free_thresh
    try:
        return OccupancyGrid(~free[::-1], spec.resolution, np.array([x0, y0]))
    except ConfigurationError as exc:
        raise doc.error(("image",), f"{image_path}: {exc}") from exc


def save_ros_map(grid: OccupancyGrid, yaml_path: str | Path) -> Path:
    """Write a grid as a ROS map: a PGM image beside a YAML file of the same stem.

    Occupied cells are black (0), free cells near-white (254), with ``map_saver``'s
    thresholds, so :func:`load_ros_map` and ``map_server`` read the grid back unchanged.

    Parameters
    ----------
    grid
        The occupancy grid.
    yaml_path
        The YAML file to write; the image is written as ``<stem>.pgm`` in its folder.

    Returns
    -------
    Path
        The image file written.

    Raises
    ------
    ConfigurationError
        When a file cannot be written.
    """
    yaml_path = Path(yaml_path)
    image_path = yaml_path.with_suffix(".pgm")
    pixels = np.where(grid.occupied[::-1], OCCUPIED_VALUE, FREE_VALUE).astype(np.uint8)
    x0, y0 = (float(v) for v in grid.origin_m)
    content: dict[str, Any] = {
        "image": image_path.name,
        "mode": "trinary",
        "resolution": float(grid.resolution_m),
        "origin": [x0, y0, 0.0],
        "negate": 0,
        "occupied_thresh": _SAVED_OCCUPIED_THRESH,
        "free_thresh": _SAVED_FREE_THRESH,
    }
    try:
        Image.fromarray(pixels).save(image_path, format="PPM")
        yaml_path.write_text(yaml.safe_dump(content, sort_keys=False), encoding="utf-8")
    except OSError as exc:
        raise ConfigurationError(f"{_KIND} {yaml_path}: cannot be written ({exc})") from exc
    return image_path


def _read_yaml(path: Path) -> Document:
    """Read a map's YAML file as a document (no line numbers: the layout is flat)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigurationError(
            f"{_KIND} {path}: cannot be read ({exc}); give the map's .yaml file"
        ) from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigurationError(f"{_KIND} {path}: not valid YAML: {exc}; fix the syntax") from exc
    if not isinstance(data, dict):
        raise ConfigurationError(
            f"{_KIND} {path}: expected a mapping of keys (image, resolution, origin, "
            f"occupied_thresh, free_thresh, ...), got {type(data).__name__}"
        )
    return Document(_KIND, str(path), "", data)


def _read_image(doc: Document, path: Path) -> FloatArray:
    """Return the (H, W) grey values 0..255 of the map's image (row 0 on top)."""
    if not path.is_file():
        raise doc.error(
            ("image",), f"no image file at {str(path)!r}; the path is relative to the YAML file"
        )
    try:
        with Image.open(path) as image:
            width, height = image.size
            if width * height > MAX_GRID_CELLS:
                raise doc.error(
                    ("image",),
                    f"{path} has {width} x {height} pixels, over the limit of "
                    f"{MAX_GRID_CELLS:,} cells; crop the map or lower its resolution",
                )
            if image.mode in _GREY_MODES:
                return np.asarray(image, dtype=np.float64)
            if image.mode in _COLOUR_MODES:
                # map_server averages the colour channels (the alpha channel aside)
                return np.asarray(image.convert("RGB"), dtype=np.float64).mean(axis=2)
            mode = image.mode
    except (OSError, UnidentifiedImageError) as exc:
        raise doc.error(("image",), f"{path} cannot be read as an image ({exc})") from exc
    raise doc.error(
        ("image",),
        f"{path} has pixel mode {mode!r}; save it as an 8-bit grey (or colour) PGM or PNG",
    )
