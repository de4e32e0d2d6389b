"""Contact sheets without PIL: a 5x7 bitmap font, numpy compositing and a zlib PNG writer.

Pure numpy and the standard library (no bpy), so the sheet's layout and text are testable alone.
Images are float arrays (h, w, 3) of display values in 0..1, row 0 at the top.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

# 5x7 glyphs, one string of 7 rows per character ('#' ink, '.' paper). Lower case is drawn as
# upper case; unknown characters as '?'.
_GLYPHS = {
    "A": ".###.|#...#|#...#|#####|#...#|#...#|#...#",
    "B": "####.|#...#|#...#|####.|#...#|#...#|####.",
    "C": ".###.|#...#|#....|#....|#....|#...#|.###.",
    "D": "####.|#...#|#...#|#...#|#...#|#...#|####.",
    "E": "#####|#....|#....|####.|#....|#....|#####",
    "F": "#####|#....|#....|####.|#....|#....|#....",
    "G": ".###.|#...#|#....|#.###|#...#|#...#|.####",
    "H": "#...#|#...#|#...#|#####|#...#|#...#|#...#",
    "I": ".###.|..#..|..#..|..#..|..#..|..#..|.###.",
    "J": "..###|...#.|...#.|...#.|...#.|#..#.|.##..",
    "K": "#...#|#..#.|#.#..|##...|#.#..|#..#.|#...#",
    "L": "#....|#....|#....|#....|#....|#....|#####",
    "M": "#...#|##.##|#.#.#|#.#.#|#...#|#...#|#...#",
    "N": "#...#|#...#|##..#|#.#.#|#..##|#...#|#...#",
    "O": ".###.|#...#|#...#|#...#|#...#|#...#|.###.",
    "P": "####.|#...#|#...#|####.|#....|#....|#....",
    "Q": ".###.|#...#|#...#|#...#|#.#.#|#..#.|.##.#",
    "R": "####.|#...#|#...#|####.|#.#..|#..#.|#...#",
    "S": ".####|#....|#....|.###.|....#|....#|####.",
    "T": "#####|..#..|..#..|..#..|..#..|..#..|..#..",
    "U": "#...#|#...#|#...#|#...#|#...#|#...#|.###.",
    "V": "#...#|#...#|#...#|#...#|#...#|.#.#.|..#..",
    "W": "#...#|#...#|#...#|#.#.#|#.#.#|#.#.#|.#.#.",
    "X": "#...#|#...#|.#.#.|..#..|.#.#.|#...#|#...#",
    "Y": "#...#|#...#|.#.#.|..#..|..#..|..#..|..#..",
    "Z": "#####|....#|...#.|..#..|.#...|#....|#####",
    "0": ".###.|#...#|#..##|#.#.#|##..#|#...#|.###.",
    "1": "..#..|.##..|..#..|..#..|..#..|..#..|.###.",
    "2": ".###.|#...#|....#|...#.|..#..|.#...|#####",
    "3": "#####|...#.|..#..|...#.|....#|#...#|.###.",
    "4": "...#.|..##.|.#.#.|#..#.|#####|...#.|...#.",
    "5": "#####|#....|####.|....#|....#|#...#|.###.",
    "6": "..##.|.#...|#....|####.|#...#|#...#|.###.",
    "7": "#####|....#|...#.|..#..|.#...|.#...|.#...",
    "8": ".###.|#...#|#...#|.###.|#...#|#...#|.###.",
    "9": ".###.|#...#|#...#|.####|....#|...#.|.##..",
    " ": ".....|.....|.....|.....|.....|.....|.....",
    ".": ".....|.....|.....|.....|.....|.##..|.##..",
    ",": ".....|.....|.....|.....|.##..|..#..|.#...",
    ":": ".....|.##..|.##..|.....|.##..|.##..|.....",
    "-": ".....|.....|.....|#####|.....|.....|.....",
    "+": ".....|..#..|..#..|#####|..#..|..#..|.....",
    "=": ".....|.....|#####|.....|#####|.....|.....",
    "/": ".....|....#|...#.|..#..|.#...|#....|.....",
    "(": "...#.|..#..|.#...|.#...|.#...|..#..|...#.",
    ")": ".#...|..#..|...#.|...#.|...#.|..#..|.#...",
    "%": "##...|##..#|...#.|..#..|.#...|#..##|...##",
    "?": ".###.|#...#|....#|...#.|..#..|.....|..#..",
    "'": "..#..|..#..|.#...|.....|.....|.....|.....",
    "_": ".....|.....|.....|.....|.....|.....|#####",
}
GLYPH_W, GLYPH_H = 5, 7


def _glyph(ch: str) -> np.ndarray:
    rows = _GLYPHS.get(ch.upper(), _GLYPHS["?"]).split("|")
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def text_mask(text: str, scale: int = 2) -> np.ndarray:
    """Boolean ink mask (h, w) of one line of text; 1 column of space between glyphs."""
    if not text:
        return np.zeros((GLYPH_H * scale, 0), bool)
    cols = []
    for ch in text:
        cols.append(_glyph(ch))
        cols.append(np.zeros((GLYPH_H, 1), bool))
    m = np.concatenate(cols[:-1], axis=1)
    return np.kron(m, np.ones((scale, scale), bool)).astype(bool)


def draw_text(img: np.ndarray, text: str, x: int, y: int, color=(1.0, 1.0, 1.0),
              scale: int = 2) -> None:
    """Draw ``text`` into img (h, w, 3) with its top-left corner at (x, y), clipped."""
    m = text_mask(text, scale)
    h, w = img.shape[:2]
    y0, x0 = max(y, 0), max(x, 0)
    y1, x1 = min(y + m.shape[0], h), min(x + m.shape[1], w)
    if y1 <= y0 or x1 <= x0:
        return
    sub = m[y0 - y:y1 - y, x0 - x:x1 - x]
    img[y0:y1, x0:x1][sub] = np.asarray(color, img.dtype)


def wrap(text: str, width_px: int, scale: int = 2) -> list[str]:
    """Split text into lines that fit width_px at this scale (words kept whole if possible)."""
    per = max(1, (width_px + scale) // ((GLYPH_W + 1) * scale))
    lines, line = [], ""
    for word in text.split():
        cand = f"{line} {word}".strip()
        if len(cand) <= per or not line:
            line = cand
        else:
            lines.append(line)
            line = word
    if line:
        lines.append(line)
    return [ln[:per] for ln in lines] or [""]


def contact_sheet(images: list[np.ndarray], captions: list[str], columns: int | None = None,
                  scale: int = 2, pad: int = 8, background=(0.08, 0.08, 0.08),
                  ink=(0.95, 0.95, 0.95)) -> np.ndarray:
    """Images side by side (``columns`` per row, default all in one row), a caption under each.
    All images must have the same size. Returns a float (H, W, 3) array."""
    if not images:
        raise ValueError("no images")
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise ValueError("all images must have the same size")
    n = len(images)
    cols = n if columns is None else max(1, min(columns, n))
    rows = -(-n // cols)
    wrapped = [wrap(c, w, scale) for c in captions] + [[""]] * (n - len(captions))
    line_h = (GLYPH_H + 3) * scale
    cap_h = max(len(wl) for wl in wrapped) * line_h + pad
    H = pad + rows * (h + cap_h + pad)
    W = pad + cols * (w + pad)
    sheet = np.empty((H, W, 3), np.float32)
    sheet[:] = background
    for k, (im, lines) in enumerate(zip(images, wrapped)):
        r, c = divmod(k, cols)
        y = pad + r * (h + cap_h + pad)
        x = pad + c * (w + pad)
        sheet[y:y + h, x:x + w] = np.clip(im[..., :3], 0.0, 1.0)
        for i, ln in enumerate(lines):
            draw_text(sheet, ln, x, y + h + pad // 2 + i * line_h, ink, scale)
    return sheet


def write_png(path: str, img: np.ndarray) -> None:
    """Write img (h, w, 3) of 0..1 display values, row 0 at the top, as an 8-bit RGB PNG."""
    a = np.clip(np.round(np.asarray(img, np.float64)[..., :3] * 255.0), 0, 255).astype(np.uint8)
    h, w = a.shape[:2]
    raw = np.concatenate([np.zeros((h, 1), np.uint8), a.reshape(h, w * 3)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    png = (b"\x89PNG\r\n\x1a\n"
           + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    with open(path, "wb") as f:
        f.write(png)


def draw_segments(img: np.ndarray, a_px: np.ndarray, b_px: np.ndarray, colors: np.ndarray) -> None:
    """Draw 1-pixel line segments from a_px to b_px ((N, 2) pixel coordinates, x right, y down
    from the top-left corner) with colours (N, 3) into img (h, w, 3), clipped to the image.
    Vectorised: every segment is sampled at one point per pixel of the longest segment."""
    a = np.asarray(a_px, np.float64).reshape(-1, 2)
    b = np.asarray(b_px, np.float64).reshape(-1, 2)
    if len(a) == 0:
        return
    ok = np.all(np.isfinite(a) & np.isfinite(b), axis=1)
    a, b, col = a[ok], b[ok], np.asarray(colors, np.float64).reshape(-1, 3)[ok]
    n = int(min(4096, np.ceil(np.max(np.abs(b - a), initial=0.0))) + 1)
    t = np.linspace(0.0, 1.0, n)
    pts = a[:, None, :] + (b - a)[:, None, :] * t[None, :, None]       # (N, n, 2)
    x = np.floor(pts[..., 0]).astype(np.int64)
    y = np.floor(pts[..., 1]).astype(np.int64)
    h, w = img.shape[:2]
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    rows = np.broadcast_to(np.arange(len(a))[:, None], x.shape)[inside]
    img[y[inside], x[inside]] = col[rows].astype(img.dtype)


def ramp(v) -> np.ndarray:
    """Blue (0) to yellow (1) colours (N, 3) for values v clipped to 0..1."""
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)[:, None]
    lo = np.array([0.15, 0.35, 1.0])
    hi = np.array([1.0, 0.9, 0.15])
    return lo + (hi - lo) * v
