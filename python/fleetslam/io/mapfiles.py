"""Occupancy maps in the ROS map_server format: a YAML file beside an image.

Grid convention of the project: ``prob[iy, ix]`` holds occupancy
probabilities in [0, 1] with NaN for unknown; row ``iy = 0`` is the lowest y;
``origin_xy`` is the world position (metres) of the lower-left corner of cell
(0, 0); ``resolution_m`` is the cell size. Images store the highest y in their
top row, so rows are flipped on the way in and out.

A map too large to hold whole as floats (a building's floor: tens of millions of
cells) is a :class:`GridBands`, read a band of rows at a time; :func:`write_map`
and the pictures take either.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Tuple, Union

import numpy as np

from .errors import FormatError, PathLike

# map_server's trinary pixel values.
OCCUPIED_PIXEL = 0
FREE_PIXEL = 254
UNKNOWN_PIXEL = 205

_STEM_SUFFIXES = (".pgm", ".yaml", ".yml")
BAND_ROWS = 256  # rows a band: 9 MB of float32 for a 9,000-cell-wide floor
_UNSEEN = object()  # a known box not yet looked for


class GridBands:
    """A grid ``prob[iy, ix]`` of ``shape`` ``(H, W)``, read a band of rows at a time:
    ``rows(start, stop)`` gives rows ``start:stop`` (clipped to the grid) as float
    probabilities, NaN unknown. ``known_box`` is ``(ix0, ix1, iy0, iy1)`` (exclusive
    ends) around the known cells, None when there are none: a reader of a grid
    cropped to its known cells passes it, :meth:`of_array` finds it when asked."""

    def __init__(self, shape: Tuple[int, int], rows: Callable[[int, int], np.ndarray],
                 known_box: Union[Optional[Tuple[int, int, int, int]], object]):
        self.shape = (int(shape[0]), int(shape[1]))
        self._known_box = known_box
        self._rows = rows

    @classmethod
    def of_array(cls, prob: np.ndarray) -> "GridBands":
        """An array held whole, as bands of its own dtype."""
        prob = np.asarray(prob)
        return cls(prob.shape, lambda start, stop: prob[start:stop], _UNSEEN)

    @property
    def known_box(self) -> Optional[Tuple[int, int, int, int]]:
        if self._known_box is _UNSEEN:  # an array's: found once, a band at a time
            cols_known = np.zeros(self.shape[1], dtype=bool)
            rows_known = np.zeros(self.shape[0], dtype=bool)
            for start, band in self.bands():
                known = ~np.isnan(band)
                cols_known |= known.any(axis=0)
                rows_known[start : start + len(band)] = known.any(axis=1)
            cols, rows = np.flatnonzero(cols_known), np.flatnonzero(rows_known)
            self._known_box = (int(cols[0]), int(cols[-1]) + 1, int(rows[0]), int(rows[-1]) + 1) if len(cols) else None
        return self._known_box

    def rows(self, start: int, stop: int) -> np.ndarray:
        return self._rows(max(0, start), max(0, min(stop, self.shape[0])))

    def bands(self, start: int = 0, stop: Optional[int] = None, band_rows: int = BAND_ROWS,
              top_down: bool = False) -> Iterator[Tuple[int, np.ndarray]]:
        """``(first row, rows)`` of each band of ``band_rows`` from ``start`` to
        ``stop`` (the grid's end when None), bottom up or, ``top_down``, from the
        highest row (an image's order)."""
        stop = self.shape[0] if stop is None else stop
        starts = range(start, stop, band_rows)
        for first in reversed(starts) if top_down else starts:
            yield first, self.rows(first, min(first + band_rows, stop))

    def dense(self) -> np.ndarray:
        """The whole grid as one array (an OccupancyGrid message needs it whole)."""
        return self.rows(0, self.shape[0])


def as_bands(prob: Union[np.ndarray, GridBands]) -> GridBands:
    """``prob`` as :class:`GridBands` (an array is wrapped; bands pass as they are)."""
    return prob if isinstance(prob, GridBands) else GridBands.of_array(prob)


def write_map(
    stem_path: PathLike,
    prob: Union[np.ndarray, GridBands],
    resolution_m: float,
    origin_xy: Tuple[float, float],
    *,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
) -> Tuple[Path, Path]:
    """Write ``STEM.pgm`` (binary P5, trinary) and ``STEM.yaml``; return both paths.

    Cells with ``prob >= occupied_thresh`` become occupied (pixel 0), cells
    with ``prob <= free_thresh`` free (254), the rest and NaN unknown (205),
    as map_server's map_saver does. ``prob`` is an array or :class:`GridBands`,
    written a band of rows at a time. A ``.pgm``/``.yaml`` suffix on
    ``stem_path`` is dropped. Parent folders are created.
    """
    if not isinstance(prob, GridBands):
        prob = np.asarray(prob)
        if prob.ndim != 2:
            raise ValueError(f"prob must be a non-empty 2D array prob[iy, ix], got shape {prob.shape}")
        if not np.issubdtype(prob.dtype, np.floating):
            prob = prob.astype(np.float64)
    grid = as_bands(prob)
    if grid.shape[0] == 0 or grid.shape[1] == 0:
        raise ValueError(f"prob must be a non-empty 2D array prob[iy, ix], got shape {grid.shape}")
    resolution_m = float(resolution_m)
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution_m must be a positive number, got {resolution_m}")
    origin_x, origin_y = (float(v) for v in origin_xy)
    if not (0.0 <= free_thresh < occupied_thresh <= 1.0):
        raise ValueError(
            f"need 0 <= free_thresh < occupied_thresh <= 1, got {free_thresh}, {occupied_thresh}"
        )

    stem = Path(stem_path)
    if stem.suffix.lower() in _STEM_SUFFIXES:
        stem = stem.with_suffix("")
    pgm_path = stem.parent / (stem.name + ".pgm")
    yaml_path = stem.parent / (stem.name + ".yaml")
    stem.parent.mkdir(parents=True, exist_ok=True)

    # A band of rows at a time, from the top image row (the highest y) down, compared
    # in float64 whatever the input's type.
    height, width = grid.shape
    with open(pgm_path, "wb") as f:
        f.write(b"P5\n# CREATOR: fleetslam %.6f m/pix\n%d %d\n255\n" % (resolution_m, width, height))
        for _, band in grid.bands(top_down=True):
            band = band.astype(np.float64)
            pixels = np.full(band.shape, UNKNOWN_PIXEL, dtype=np.uint8)
            with np.errstate(invalid="ignore"):
                pixels[band <= free_thresh] = FREE_PIXEL
                pixels[band >= occupied_thresh] = OCCUPIED_PIXEL
            f.write(pixels[::-1].tobytes())

    lines = [
        f"image: {_yaml_scalar(pgm_path.name)}",
        "mode: trinary",
        f"resolution: {_yaml_float(resolution_m)}",
        f"origin: [{_yaml_float(origin_x)}, {_yaml_float(origin_y)}, 0.0]",
        "negate: 0",
        f"occupied_thresh: {_yaml_float(occupied_thresh)}",
        f"free_thresh: {_yaml_float(free_thresh)}",
    ]
    yaml_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return pgm_path, yaml_path


def read_map(yaml_path: PathLike) -> Tuple[np.ndarray, float, Tuple[float, float]]:
    """Read a map_server map into ``(prob, resolution_m, origin_xy)``.

    The image (``image:``, relative to the YAML's folder) may be PGM (P5
    binary, 8 or 16 bit, or P2 ASCII) or anything matplotlib reads (PNG).
    Colour pixels are the mean of their colour channels. Following
    map_server, ``p = (255 - value) / 255`` (``value / 255`` with
    ``negate: 1``); in ``trinary`` mode ``p > occupied_thresh`` gives 1.0,
    ``p < free_thresh`` 0.0 and the rest NaN; ``scale`` mode gives
    ``(1 + 98 * ratio) / 100`` in between (NaN for transparent pixels);
    ``raw`` mode gives ``value / 100`` for values 0..100, NaN otherwise.
    ``negate``, ``mode`` and the thresholds default to 0, trinary, 0.65 and
    0.196 when absent. A non-zero origin yaw is refused (the grid convention
    has no rotation).
    """
    yaml_path = Path(yaml_path)
    keys, key_lines = _read_flat_yaml(yaml_path)

    def need(key: str) -> _YamlValue:
        if key not in keys:
            raise FormatError(yaml_path, "missing required key", field=key)
        return keys[key]

    def number(key: str, default: Optional[float] = None) -> float:
        if key not in keys and default is not None:
            return default
        value = need(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FormatError(yaml_path, f"not a number: {value!r}", key_lines[key], key)
        return float(value)

    image_name = need("image")
    if not isinstance(image_name, str) or not image_name:
        raise FormatError(yaml_path, f"not a file name: {image_name!r}", key_lines.get("image"), "image")
    resolution_m = number("resolution")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise FormatError(
            yaml_path, f"must be a positive number, got {resolution_m}", key_lines.get("resolution"), "resolution"
        )
    origin = need("origin")
    origin_line = key_lines.get("origin")
    if not isinstance(origin, list) or len(origin) not in (2, 3):
        raise FormatError(yaml_path, f"expected [x, y, yaw], got {origin!r}", origin_line, "origin")
    try:
        origin_values = [float(v) for v in origin]
    except (TypeError, ValueError):
        raise FormatError(yaml_path, f"not numbers: {origin!r}", origin_line, "origin") from None
    if not all(math.isfinite(v) for v in origin_values):
        raise FormatError(yaml_path, f"not finite: {origin!r}", origin_line, "origin")
    if len(origin_values) == 3 and abs(origin_values[2]) > 1e-9:
        raise FormatError(
            yaml_path, f"rotated maps (yaw {origin_values[2]}) are not supported", origin_line, "origin"
        )
    negate_value = keys.get("negate", 0)
    if isinstance(negate_value, bool):
        negate = negate_value
    elif negate_value in (0, 1):
        negate = bool(negate_value)
    else:
        raise FormatError(yaml_path, f"expected 0 or 1, got {negate_value!r}", key_lines.get("negate"), "negate")
    occupied_thresh = number("occupied_thresh", 0.65)
    free_thresh = number("free_thresh", 0.196)
    if not 0.0 <= free_thresh < occupied_thresh <= 1.0:
        raise FormatError(
            yaml_path,
            f"need 0 <= free_thresh < occupied_thresh <= 1, got {free_thresh} and {occupied_thresh}",
            key_lines.get("free_thresh"),
            "free_thresh",
        )
    mode = keys.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise FormatError(
            yaml_path, f"expected trinary, scale or raw, got {mode!r}", key_lines.get("mode"), "mode"
        )

    image_path = Path(image_name)
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    value, alpha = read_image(image_path, raw=(mode == "raw"))

    if negate:
        value = 255.0 - value
    if mode == "raw":
        prob = np.where((value >= 0) & (value <= 100), value / 100.0, np.nan)
    else:
        occ = (255.0 - value) / 255.0
        if mode == "trinary":
            prob = np.full(value.shape, np.nan)
        else:
            ratio = (occ - free_thresh) / (occupied_thresh - free_thresh)
            prob = (1.0 + 98.0 * ratio) / 100.0
            if alpha is not None:
                prob[alpha <= 0] = np.nan
        prob[occ > occupied_thresh] = 1.0
        prob[occ < free_thresh] = 0.0
    prob = np.ascontiguousarray(prob[::-1])  # row 0 = lowest y
    return prob, resolution_m, (origin_values[0], origin_values[1])


# --------------------------------------------------------------------------
# YAML (the flat subset map_server files use)

_YamlValue = Union[str, int, float, bool, None, List[object]]


def _yaml_float(value: float) -> str:
    """Fixed-point with a dot (YAML 1.1 readers take ``1e-05`` for a string)."""
    text = f"{float(value):.9f}".rstrip("0")
    text = text + "0" if text.endswith(".") else text
    return "0.0" if text == "-0.0" else text


def _yaml_scalar(text: str) -> str:
    if re.fullmatch(r"[A-Za-z0-9_./-][A-Za-z0-9_. /+-]*", text) and not text.endswith(" "):
        return text
    return json.dumps(text)  # a JSON string is a YAML double-quoted scalar


def _strip_comment(text: str) -> str:
    """Drop a ``#`` comment that is not inside quotes."""
    quote = None
    for i, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or text[i - 1] in " \t"):
            return text[:i]
    return text


def _parse_scalar(text: str) -> _YamlValue:
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        if text[0] == '"':
            try:
                return json.loads(text)
            except ValueError:
                return text[1:-1]
        return text[1:-1].replace("''", "'")
    lowered = text.lower()
    if lowered in ("", "~", "null"):
        return None
    if lowered in ("true", "yes", "on"):
        return True
    if lowered in ("false", "no", "off"):
        return False
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _read_flat_yaml(path: Path) -> Tuple[Dict[str, _YamlValue], Dict[str, int]]:
    """Read ``key: value`` lines into values and the line number of each key."""
    keys: Dict[str, _YamlValue] = {}
    lines: Dict[str, int] = {}
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for line_no, line in enumerate(f, start=1):
            text = _strip_comment(line).strip()
            if not text or text in ("---", "..."):
                continue
            key, sep, rest = text.partition(":")
            key = key.strip().strip("'\"")
            if not sep or not key:
                raise FormatError(path, f"expected 'key: value', got {text!r}", line_no)
            rest = rest.strip()
            if rest.startswith("["):
                if not rest.endswith("]"):
                    raise FormatError(path, f"unterminated list {rest!r}", line_no, key)
                inner = rest[1:-1].strip()
                value: _YamlValue = [_parse_scalar(p) for p in inner.split(",")] if inner else []
            else:
                value = _parse_scalar(rest)
            keys[key] = value
            lines[key] = line_no
    return keys, lines


# --------------------------------------------------------------------------
# Images


def read_image(path: Path, raw: bool) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """Return ``(value, alpha)``: grey values on a 0..255 scale and the alpha
    channel (0..255) where there is one."""
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic in (b"P5", b"P2"):
        return _read_pgm(path, raw), None
    try:
        import matplotlib.image as mpimg

        data = np.asarray(mpimg.imread(str(path)))
    except OSError:
        raise
    except Exception as error:  # PIL/matplotlib raise a zoo of types
        raise FormatError(path, f"cannot read image: {error}") from None
    if data.dtype.kind == "f":
        data = data.astype(np.float64) * 255.0  # PNGs load as floats in [0, 1]
    else:
        data = data.astype(np.float64) * (255.0 / np.iinfo(data.dtype).max)
    alpha = None
    if data.ndim == 3:
        if data.shape[2] in (2, 4):
            alpha = data[:, :, -1]
            data = data[:, :, :-1]
        data = data.mean(axis=2)
    if data.ndim != 2:
        raise FormatError(path, f"unexpected image shape {data.shape}")
    return np.round(data), alpha


def _read_pgm(path: Path, raw: bool) -> np.ndarray:
    blob = Path(path).read_bytes()
    magic = blob[:2]
    tokens: List[bytes] = []
    pos = 2
    names = ("width", "height", "maxval")
    while len(tokens) < 3:
        while pos < len(blob) and blob[pos : pos + 1].isspace():
            pos += 1
        if pos < len(blob) and blob[pos : pos + 1] == b"#":
            end = blob.find(b"\n", pos)
            pos = len(blob) if end < 0 else end + 1
            continue
        start = pos
        while pos < len(blob) and not blob[pos : pos + 1].isspace() and blob[pos : pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise FormatError(path, "header ends early", field=names[len(tokens)])
        tokens.append(blob[start:pos])
    header = []
    for name, token in zip(names, tokens):
        try:
            number = int(token)
        except ValueError:
            raise FormatError(path, f"not an integer: {token!r}", field=name) from None
        if number <= 0 or (name == "maxval" and number > 65535):
            raise FormatError(path, f"out of range: {number}", field=name)
        header.append(number)
    width, height, maxval = header
    count = width * height
    if magic == b"P5":
        pos += 1  # the single whitespace after maxval
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        need = count * dtype.itemsize
        if len(blob) - pos < need:
            raise FormatError(path, f"raster has {len(blob) - pos} bytes, expected {need}", field="raster")
        values = np.frombuffer(blob, dtype=dtype, count=count, offset=pos)
    else:
        text = re.sub(rb"#[^\n]*", b" ", blob[pos:])
        try:
            values = np.array(text.split(), dtype=np.int64)
        except ValueError:
            raise FormatError(path, "non-integer pixel value", field="raster") from None
        if values.size < count:
            raise FormatError(path, f"raster has {values.size} values, expected {count}", field="raster")
        values = values[:count]
    values = values.astype(np.float64).reshape(height, width)
    if maxval != 255 and not raw:
        values = np.round(values * (255.0 / maxval))
    return values


__all__ = ["read_map", "write_map", "OCCUPIED_PIXEL", "FREE_PIXEL", "UNKNOWN_PIXEL"]
