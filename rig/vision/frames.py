"""Input for the pipeline: a raw Bayer mosaic or a grey/RGB image, seen through one small interface.

`FrameView` never converts the whole frame. It offers what the stages need:
- `coarse(factor)`: a grey image reduced by an even factor (block means, cv2.INTER_AREA). From a
  Bayer mosaic every block holds whole 2x2 cells, so it is grey without demosaicing;
- `crop(x0, y0, x1, y1, scale)`: a grey crop at 1/scale resolution, black level removed (from a
  mosaic at scale 1 only that crop is demosaiced);
- `row_means(...)`: mean of each sensor row over a span of columns at full row resolution, from
  the green pixels of a mosaic (one colour, so rows are comparable) or the grey image.

Image lists (`list_images`: folders in natural order, one file per frame; an entry named as an
image that is not a file, such as a FIFO or a symlink loop, is skipped and named in a warning). File loading (`load_file`): DNG via rawpy (kept as a mosaic, the fast path), TIFF with tifffile
(memory-mapped when uncompressed: the coarse image then reads two rows in every block and the
crops only their own pixels), everything else through OpenCV. The file's EXIF orientation tag
(JPEG, PNG, TIFF), read from its header, rides on the view (`exif_orientation`) for
rig.vision.orientation; the pixels stay as stored.

No file is trusted to be small: only regular files are read (a FIFO or a device would block or
never end), and the size a TIFF, DNG, PNG or JPEG declares is checked against MAX_DECODED_BYTES
before anything is decoded (a 2 MB compressed TIFF can declare gigabytes).
"""

from __future__ import annotations

import errno
import io
import logging
import re
import stat
import struct
from pathlib import Path

import cv2
import numpy as np

from rig.errors import ImageError
from rig.imaging.raw import read_dng_bayer

log = logging.getLogger("rig.vision")

IMAGE_SUFFIXES = (".dng", ".tif", ".tiff", ".png", ".jpg", ".jpeg")
MAX_DECODED_BYTES = 1 << 28      # 256 MiB decoded; a full IMX219 frame as 16-bit RGB is 48 MB


def natural_key(name: str) -> list:
    """Sort key that puts VLP_6_2 before VLP_6_10."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def list_images(paths, prefer_raw: bool = False) -> list[Path]:
    """Files as given, folders expanded to their images in natural order, one per stem: the
    TIFF/PNG/JPEG of a frame rather than its DNG, or the DNG with `prefer_raw`."""
    out: list[Path] = []
    for arg in paths:
        path = Path(arg)
        if not path.is_dir():
            out.append(path)
            continue
        by_stem: dict[str, list[Path]] = {}
        skipped = []
        for child in path.iterdir():
            if child.suffix.lower() not in IMAGE_SUFFIXES:
                continue
            kind = _not_a_file(child)
            if kind:
                skipped.append(f"{child.name} ({kind})")
            else:
                by_stem.setdefault(child.stem, []).append(child)
        if skipped:
            log.warning("%s: skipped %d entr%s named as images that cannot be read as files: %s", path,
                        len(skipped), "y" if len(skipped) == 1 else "ies", ", ".join(sorted(skipped, key=natural_key)))
        for stem in sorted(by_stem, key=natural_key):
            choices = sorted(by_stem[stem], key=lambda p: (p.suffix.lower() == ".dng") != prefer_raw)
            out.append(choices[0])
    return out


def _not_a_file(path: Path) -> str:
    """What keeps `path` from being read as an image file ("" for a regular file, or a link to one)."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symlink loop"
        return "a broken symlink" if path.is_symlink() else exc.strerror or str(exc)
    if stat.S_ISREG(mode):
        return ""
    for test, kind in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device")):
        if test(mode):
            return kind
    return "not a regular file"


_BAYER_TO_GREY = {"BGGR": cv2.COLOR_BayerBGGR2GRAY, "RGGB": cv2.COLOR_BayerRGGB2GRAY,
                  "GRBG": cv2.COLOR_BayerGRBG2GRAY, "GBRG": cv2.COLOR_BayerGBRG2GRAY}
# Column parity of the green pixel in even and odd rows for each pattern.
_GREEN_COLUMN = {"BGGR": (1, 0), "RGGB": (1, 0), "GRBG": (0, 1), "GBRG": (0, 1)}


class FrameView:
    """One frame, mosaic or image, with the accessors the pipeline uses."""

    def __init__(self, data: np.ndarray, *, pattern: str | None = None, black_level: float = 0.0,
                 mapped: bool = False):
        if pattern is not None:
            pattern = pattern.upper()
            if pattern not in _BAYER_TO_GREY:
                raise ImageError(f"unknown Bayer pattern {pattern!r}; expected one of {', '.join(_BAYER_TO_GREY)}")
            if data.ndim != 2:
                raise ImageError(f"a Bayer mosaic must be 2-D, got shape {data.shape}")
        elif data.ndim == 3 and data.shape[2] in (3, 4):
            data = data[:, :, :3]
        elif data.ndim != 2:
            raise ImageError(f"expected a grey (H, W) or colour (H, W, 3) image, got shape {data.shape}")
        if data.size == 0:
            raise ImageError("empty image")
        if data.dtype not in (np.uint8, np.uint16, np.float32):
            data = data.astype(np.float32)
        self.data = data
        self.mapped = mapped and pattern is None     # a memory-mapped file: read as little as we can
        self.pattern = pattern
        self.black_level = float(black_level)
        self.height, self.width = data.shape[:2]
        self.exif_orientation: int | None = None     # the file's EXIF orientation tag, where it has one
        self.full_scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(data.dtype, 1.0)

    @property
    def is_mosaic(self) -> bool:
        return self.pattern is not None

    def coarse(self, factor: int) -> np.ndarray:
        """Grey image reduced `factor` times (even for a mosaic), float32, black removed."""
        size = (max(self.width // factor, 1), max(self.height // factor, 1))
        src = self.data[: size[1] * factor, : size[0] * factor]
        if self.mapped and factor >= 4:
            # Two rows of every block (its first and its middle one) instead of all of them: a
            # mapped file is then read only in part; stripes still show, as in the full mean.
            src = np.ascontiguousarray(src[:: factor // 2])
        if src.ndim == 3:
            # Channels side by side in one row: one block mean over pixels and channels at once
            # (cv2's fast single-channel path), which is the grey block mean.
            src = np.ascontiguousarray(src).reshape(src.shape[0], -1)
        small = cv2.resize(src, size, interpolation=cv2.INTER_AREA)
        return small.astype(np.float32) - np.float32(self.black_level)

    def crop(self, x0: int, y0: int, x1: int, y1: int, scale: int) -> np.ndarray:
        """Grey crop of [x0, x1) x [y0, y1) at 1/scale resolution (x0, y0 multiples of scale)."""
        part = self.data[y0:y1, x0:x1]
        h, w = (part.shape[0] // scale) * scale, (part.shape[1] // scale) * scale
        part = part[:h, :w]
        if scale == 1 and self.is_mosaic:
            grey = cv2.cvtColor(np.ascontiguousarray(part), _BAYER_TO_GREY[crop_pattern(self.pattern, x0, y0)])
            grey = grey.astype(np.float32)
        elif scale > 1:                            # block means; whole Bayer cells for even scales
            part = np.ascontiguousarray(part)
            if part.ndim == 3:                     # channels side by side: the grey block mean
                part = part.reshape(h, -1)
            grey = cv2.resize(part, (w // scale, h // scale), interpolation=cv2.INTER_AREA).astype(np.float32)
        else:
            grey = part.astype(np.float32)
            if grey.ndim == 3:
                grey = grey.mean(axis=2)
        return grey - np.float32(self.black_level)

    def row_means(self, y0: int, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean over columns [left[i], right[i]) of sensor row y0 + i, and the pixel count used."""
        n = len(left)
        left, right = np.asarray(left, np.int64), np.asarray(right, np.int64)
        step = 2 if self.is_mosaic else 1
        x0 = int(left.min())
        x0 -= x0 % step                    # even, so column parity is the sensor's
        x1 = max(int(right.max()), x0)
        part = self.data[y0:y0 + n, x0:x1]
        if part.ndim == 3:
            part = part[:, :, 1]            # green: the channel with the most signal
        offset = np.zeros(n, np.int64)      # per row: first used column of the block, from x0
        if self.is_mosaic:
            # the green pixels only: in each row every other column, starting at its parity
            even, odd = _GREEN_COLUMN[self.pattern]
            first = y0 % 2                 # the index of the block's first even sensor row
            offset[first::2], offset[1 - first::2] = even, odd
            width = (x1 - x0 + 1) // 2
            green = np.zeros((n, width), np.float32)
            for parity in range(min(n, 2)):  # rows of one parity share their green columns
                columns = part[parity::2, offset[parity]::2]
                green[parity::2, :columns.shape[1]] = columns
            part = green
        else:
            part = part.astype(np.float32)
        lo = -((x0 + offset - left) // step)          # ceil((left - x0 - offset) / step)
        hi = np.maximum(-((x0 + offset - right) // step), lo)
        columns = np.arange(part.shape[1])
        use = (columns >= lo[:, None]) & (columns < hi[:, None])
        counts = (hi - lo).astype(np.float32)
        sums = np.einsum("ij,ij->i", part, use.astype(np.float32)) - counts * np.float32(self.black_level)
        return sums / np.maximum(counts, 1), counts


def crop_pattern(pattern: str, x0: int, y0: int) -> str:
    """The Bayer pattern name of a crop that starts at (x0, y0)."""
    if x0 % 2:
        pattern = pattern[1] + pattern[0] + pattern[3] + pattern[2]
    if y0 % 2:
        pattern = pattern[2:] + pattern[:2]
    return pattern


def image_to_view(array: np.ndarray) -> FrameView:
    """A grey or RGB image (8/16-bit or float) as a FrameView."""
    return FrameView(np.asarray(array))


def load_file(path: str | Path) -> FrameView:
    """Read a DNG (kept as its mosaic), TIFF, PNG or JPEG; ImageError when unreadable."""
    path = Path(path)
    try:
        info = path.stat()
    except OSError as exc:
        raise ImageError(f"{path}: cannot read: {exc.strerror}") from exc
    if not stat.S_ISREG(info.st_mode):
        raise ImageError(f"{path}: not a regular file")
    if path.suffix.lower() in (".tif", ".tiff"):
        _check_declared_size(path, path.name)
        image = _read_tiff_path(path)
        if image is not None:
            view = _view_named(image, path.name, mapped=isinstance(image, np.memmap))
            view.exif_orientation = _tiff_orientation(path)
            return view
    if info.st_size > MAX_DECODED_BYTES:
        raise ImageError(f"{path.name}: {info.st_size / 2**20:.0f} MiB, more than the "
                         f"{MAX_DECODED_BYTES >> 20} MiB an image may have; not read")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageError(f"{path}: cannot read: {exc.strerror}") from exc
    return decode_bytes(data, path.name)


def _read_tiff_path(path: Path) -> np.ndarray | None:
    """A TIFF from its file with tifffile: memory-mapped when it is uncompressed and contiguous
    (the rig's and the simulator's are), so only the parts the pipeline looks at are read; else
    decoded whole. None if tifffile cannot, so the general decoder gets its turn and names the
    problem."""
    import logging

    import tifffile
    tiff_log = logging.getLogger("tifffile")
    level = tiff_log.level
    tiff_log.setLevel(logging.ERROR)           # a damaged file is reported by us, once
    try:
        try:
            image = tifffile.memmap(path, mode="r")
        except ValueError:                     # compressed or not contiguous: decode it
            image = tifffile.imread(path)
    except Exception:                          # tifffile raises many kinds for damaged files
        return None
    finally:
        tiff_log.setLevel(level)
    return image if image.size else None


def _view_named(image: np.ndarray, name: str, mapped: bool = False) -> FrameView:
    try:
        return FrameView(image, mapped=mapped)
    except ImageError as exc:
        raise ImageError(f"{name}: {exc}") from exc


def decode_bytes(data: bytes, name: str = "<image>") -> FrameView:
    if not data:
        raise ImageError(f"{name}: empty file")
    _check_declared_size(data, name)
    if name.lower().endswith(".dng"):
        bayer, pattern, black, _white = read_dng_bayer(data, name)
        return FrameView(bayer, pattern=pattern, black_level=black)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:               # OpenCV's own limits and decoder faults
        raise ImageError(f"{name}: cannot decode: {exc.err or exc}") from exc
    if image is None and data[:4] in (b"II*\x00", b"MM\x00*"):
        image = _read_tiff(data, name)
    # OpenCV gives BGR: left as it is, since the pipeline uses the channel mean and green only.
    if image is None or image.size == 0:
        raise ImageError(f"{name}: not a readable DNG, TIFF, PNG or JPEG image")
    view = _view_named(image, name)
    view.exif_orientation = exif_orientation(data)
    return view


def exif_orientation(data: bytes) -> int | None:
    """The EXIF orientation tag (274) of a JPEG, PNG (eXIf chunk) or TIFF held in `data`; None
    where it has none. Read from the header only; a damaged tag is no tag."""
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_orientation(io.BytesIO(data))
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        at = data.find(b"eXIf")
        if at < 4:
            return None
        length = struct.unpack(">I", data[at - 4:at])[0]
        return _tiff_orientation(io.BytesIO(data[at + 4:at + 4 + length]))
    if data[:2] != b"\xff\xd8":
        return None
    at = 2
    while at + 4 <= len(data) and data[at] == 0xFF:
        marker, length = data[at + 1], struct.unpack(">H", data[at + 2:at + 4])[0]
        if marker == 0xE1 and data[at + 4:at + 10] == b"Exif\x00\x00":
            return _tiff_orientation(io.BytesIO(data[at + 10:at + 2 + length]))
        if marker == 0xDA:                     # the image data starts: no EXIF before it
            return None
        at += 2 + length
    return None


def _tiff_orientation(source) -> int | None:
    """Tag 274 of a TIFF structure's first IFD (a TIFF file, or the TIFF inside an EXIF block)."""
    import logging

    import tifffile
    tiff_log = logging.getLogger("tifffile")
    level = tiff_log.level
    tiff_log.setLevel(logging.CRITICAL)        # an EXIF block has no image data, which it reports
    try:
        with tifffile.TiffFile(source) as tif:
            tag = tif.pages.first.tags.get(274)
            value = int(tag.value) if tag is not None else None
    except Exception:                          # a damaged block: no tag
        return None
    finally:
        tiff_log.setLevel(level)
    return value if value in range(1, 9) else None


def _check_declared_size(source: Path | bytes, name: str) -> None:
    """ImageError when the image declares more than MAX_DECODED_BYTES (read from its header only)."""
    declared = _declared_bytes(source)
    if declared is not None and declared > MAX_DECODED_BYTES:
        raise ImageError(f"{name}: declares {declared / 2**20:.0f} MiB of pixels, more than the "
                         f"{MAX_DECODED_BYTES >> 20} MiB an image may decode to; not decoded")


def _declared_bytes(source: Path | bytes) -> int | None:
    """Decoded size in bytes that a TIFF/DNG (every IFD and SubIFD), PNG or JPEG header
    declares; None where the header says nothing readable (the decoder then names the fault)."""
    head = source[:4] if isinstance(source, bytes) else _head(source, 4)
    if head in (b"II*\x00", b"MM\x00*"):
        return _tiff_declared_bytes(source)
    data = source if isinstance(source, bytes) else _head(source, 1 << 16)
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 26:
        width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
        channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(colour, 4)
        return width * height * channels * max(1, depth // 8)
    if data[:2] == b"\xff\xd8":
        return _jpeg_declared_bytes(data)
    return None


def _head(path: Path, n: int) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def _tiff_declared_bytes(source: Path | bytes) -> int | None:
    import tifffile
    try:
        with tifffile.TiffFile(io.BytesIO(source) if isinstance(source, bytes) else source) as tif:
            largest = 0
            for page in tif.pages:
                largest = max(largest, _page_bytes(page))
                for offset in page.subifds or ():
                    tif.filehandle.seek(offset)
                    largest = max(largest, _page_bytes(tifffile.TiffPage(tif, index=0)))
            return largest
    except Exception:                          # a damaged header: the decoder reports it
        return None


def _page_bytes(page) -> int:
    return int(np.prod(page.shape, dtype=np.int64)) * page.dtype.itemsize if page.dtype is not None else 0


def _jpeg_declared_bytes(data: bytes) -> int | None:
    at = 2
    while at + 9 < len(data):
        if data[at] != 0xFF:
            return None
        marker, length = data[at + 1], struct.unpack(">H", data[at + 2:at + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):      # a start of frame
            height, width, channels = struct.unpack(">HHB", data[at + 5:at + 10])
            return width * height * channels
        at += 2 + length
    return None


def _read_tiff(data: bytes, name: str) -> np.ndarray:
    import tifffile
    try:
        return tifffile.imread(io.BytesIO(data))
    except Exception as exc:   # tifffile raises many kinds for damaged files
        raise ImageError(f"{name}: not a readable TIFF: {exc}") from exc
