"""Encode simulated selfie videos the way phones write them: H.264 8-bit or HEVC Main10 (HLG-tagged).

Frames are handed over one at a time in DISPLAY orientation (what a viewer shows); the writer stores them
rotated with a display matrix saying so, like a phone held in portrait. Timestamps use a fine time base
(1/90000 s) so variable-frame-rate jitter survives muxing exactly. Memory stays at about one frame.
"""

from __future__ import annotations

import fractions
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import av
import cv2
import numpy as np
from av.video.reformatter import ColorPrimaries, ColorRange, Colorspace, ColorTrc

log = logging.getLogger(__name__)

CODECS = ("h264", "hevc")
ROTATIONS = (0, 90, -90, 180)
TIME_BASE = fractions.Fraction(1, 90000)


class VideoSpecError(ValueError):
    """A video specification is impossible (odd size, unknown codec, bad rotation)."""


@dataclass(frozen=True)
class VideoSpec:
    """What one simulated take's video is.

    ``width`` x ``height`` is the size of the STORED frames (the sensor's landscape size on a phone);
    ``rotation_deg`` is the counter-clockwise display rotation PyAV reports back as ``frame.rotation``, so
    a clip stored 1920x1080 with rotation 90 displays as 1080x1920; ``mirrored`` adds a left-right flip to
    the display matrix, after the rotation (the stored pixels are the display's mirror image).
    """

    codec: str = "h264"
    width: int = 1920
    height: int = 1080
    fps: float = 30.0
    duration_s: float = 2.0
    rotation_deg: int = 0
    mirrored: bool = False
    vfr: bool = False
    vfr_jitter: float = 0.3  # +- fraction of a frame interval; < 0.5 keeps timestamps increasing
    crf: int = 23
    preset: str = "ultrafast"
    # Fixed (not tied to --workers) because x264's output depends on its thread count; the simulator
    # promises identical files whatever the pool size.
    encoder_threads: int = 1

    def __post_init__(self) -> None:
        if self.codec not in CODECS:
            raise VideoSpecError(f"codec must be one of {CODECS}, found {self.codec!r}")
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise VideoSpecError(f"frame size must be even and >= 16 px, found {self.width}x{self.height}")
        if self.rotation_deg not in ROTATIONS:
            raise VideoSpecError(f"rotation must be one of {ROTATIONS}, found {self.rotation_deg}")
        if not 1 <= self.fps <= 240:
            raise VideoSpecError(f"fps must be within 1..240, found {self.fps}")
        if self.duration_s <= 0:
            raise VideoSpecError(f"duration must be positive, found {self.duration_s}")
        if not 0 <= self.vfr_jitter < 0.5:
            raise VideoSpecError(f"vfr_jitter must be within [0, 0.5), found {self.vfr_jitter}")

    @property
    def n_frames(self) -> int:
        return max(1, int(round(self.duration_s * self.fps)))

    @property
    def display_size(self) -> tuple[int, int]:
        """(width, height) as displayed, after rotation."""
        if self.rotation_deg in (90, -90):
            return self.height, self.width
        return self.width, self.height

    @property
    def bit_depth(self) -> int:
        return 10 if self.codec == "hevc" else 8

    def frame_times_s(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Presentation times (n_frames,), exact multiples of the 1/90000 s time base.

        With ``vfr`` every interval is jittered (from ``rng``); the first frame stays at 0.
        """
        ideal = np.arange(self.n_frames, dtype=np.float64) / self.fps
        if self.vfr:
            if rng is None:
                raise VideoSpecError("a variable-frame-rate clip needs a random generator for its jitter")
            jitter = rng.uniform(-self.vfr_jitter, self.vfr_jitter, self.n_frames) / self.fps
            jitter[0] = 0.0
            ideal = ideal + jitter
        ticks = np.round(ideal * TIME_BASE.denominator).astype(np.int64)
        if np.any(np.diff(ticks) <= 0):  # unreachable with jitter < 0.5 at <= 240 fps; guard anyway
            raise VideoSpecError("frame timestamps are not strictly increasing")
        return ticks / TIME_BASE.denominator


def _hlg_lut() -> np.ndarray:
    """8-bit display value -> HLG signal in [0, 1]: BT.1886 (gamma 2.4) to light, then the HLG OETF.

    No tone mapping beyond that: 8-bit white becomes HLG 1.0. The 10-bit samples thus differ from the
    8-bit H.264 ones, as an iPhone HLG clip differs from an SDR one; ingest maps them back explicitly.
    """
    v = np.arange(256, dtype=np.float64) / 255.0
    light = v**2.4
    a, b, c = 0.17883277, 0.28466892, 0.55991073
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = np.where(light <= 1 / 12, np.sqrt(3 * light), a * np.log(np.maximum(12 * light - b, 1e-12)) + c)
    return np.clip(sig, 0, 1).astype(np.float32)


_HLG_LUT = _hlg_lut()
# (Kr, Kb) of the Y'CbCr matrix: BT.709 for the 8-bit SDR clips, BT.2020 (non-constant luminance) for HLG.
_KRB = {8: (0.2126, 0.0722), 10: (0.2627, 0.0593)}


def rgb_to_yuv420(rgb: np.ndarray, bit_depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W, 3) RGB (uint8 display values, or float 0..255) -> limited-range Y, Cb, Cr planes, 4:2:0.

    8 bit: BT.709 matrix, uint8. 10 bit: HLG signal, BT.2020 matrix, uint16 0..1023. H and W must be even;
    chroma is the mean of each 2x2 block.
    """
    h, w = rgb.shape[:2]
    if h % 2 or w % 2:
        raise VideoSpecError(f"4:2:0 needs an even size, found {w}x{h}")
    if bit_depth == 10:
        idx = np.clip(np.asarray(rgb) + 0.5, 0, 255).astype(np.uint8)
        e = _HLG_LUT[idx]
    else:
        e = np.asarray(rgb, dtype=np.float32) * (1.0 / 255.0)
    kr, kb = _KRB[bit_depth]
    kg = 1.0 - kr - kb
    y = kr * e[:, :, 0] + kg * e[:, :, 1] + kb * e[:, :, 2]
    cb = (e[:, :, 2] - y) / (2 * (1 - kb))
    cr = (e[:, :, 0] - y) / (2 * (1 - kr))
    cb = cb.reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))
    cr = cr.reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))
    scale = 1 << (bit_depth - 8)
    dtype = np.uint16 if bit_depth > 8 else np.uint8
    top = (1 << bit_depth) - 1

    def q(x: np.ndarray, off: float, span: float) -> np.ndarray:
        return np.clip(x * (span * scale) + off * scale + 0.5, 0, top).astype(dtype)

    return q(y, 16, 219), q(cb, 128, 224), q(cr, 128, 224)


class PlanarFrame:
    """A 4:2:0 frame in display orientation: one packed buffer (PyAV's layout) with Y, U, V plane views."""

    def __init__(self, width: int, height: int, bit_depth: int):
        if width % 2 or height % 2:
            raise VideoSpecError(f"4:2:0 needs an even size, found {width}x{height}")
        self.width, self.height, self.bit_depth = width, height, bit_depth
        self.buf = np.zeros((height * 3 // 2, width), np.uint16 if bit_depth > 8 else np.uint8)
        flat = self.buf.reshape(-1)
        n = width * height
        self.y = flat[:n].reshape(height, width)
        self.u = flat[n : n * 5 // 4].reshape(height // 2, width // 2)
        self.v = flat[n * 5 // 4 :].reshape(height // 2, width // 2)

    @property
    def planes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.y, self.u, self.v

    @classmethod
    def from_rgb(cls, rgb: np.ndarray, bit_depth: int) -> PlanarFrame:
        h, w = rgb.shape[:2]
        out = cls(w, h, bit_depth)
        for y0 in range(0, h, 128):  # in strips: a 4K frame in float would be ~100 MB per temporary
            out.paste_rgb(rgb[y0 : y0 + 128], 0, y0)
        return out

    def copy(self) -> PlanarFrame:
        out = PlanarFrame(self.width, self.height, self.bit_depth)
        out.buf[...] = self.buf
        return out

    def paste_rgb(self, rgb: np.ndarray, x0: int, y0: int) -> None:
        """Overwrite the region at (x0, y0) (even) with an RGB patch of even size."""
        if x0 % 2 or y0 % 2:
            raise VideoSpecError(f"4:2:0 patches start on even pixels, found ({x0}, {y0})")
        h, w = rgb.shape[:2]
        y, u, v = rgb_to_yuv420(rgb, self.bit_depth)
        self.y[y0 : y0 + h, x0 : x0 + w] = y
        self.u[y0 // 2 : (y0 + h) // 2, x0 // 2 : (x0 + w) // 2] = u
        self.v[y0 // 2 : (y0 + h) // 2, x0 // 2 : (x0 + w) // 2] = v


class VideoWriter:
    """Write one clip frame by frame: ``with VideoWriter(path, spec) as w: w.write(rgb, time_s)``.

    The file appears under ``path`` only when the writer closes without error (write to a temporary name
    from :func:`protocols.atomic_path` and let the caller rename it).
    """

    def __init__(self, path: Path, spec: VideoSpec):
        self.path = Path(path)
        self.spec = spec
        self._container = av.open(str(self.path), mode="w", format="mp4")
        try:
            self._stream = self._open_stream()
        except Exception:
            self._container.close()
            raise
        self._count = 0

    def _open_stream(self):  # type: ignore[no-untyped-def]
        spec = self.spec
        rate = fractions.Fraction(spec.fps).limit_denominator(1001)
        threads = str(max(1, spec.encoder_threads))
        if spec.codec == "h264":
            stream = self._container.add_stream("libx264", rate=rate)
            stream.pix_fmt = "yuv420p"
            stream.options = {"preset": spec.preset, "crf": str(spec.crf), "threads": threads}
            cc = stream.codec_context
            cc.color_primaries = int(ColorPrimaries.BT709)
            cc.color_trc = int(ColorTrc.BT709)
            cc.colorspace = int(Colorspace.ITU709)
            cc.color_range = int(ColorRange.MPEG)
        else:
            stream = self._container.add_stream("libx265", rate=rate)
            stream.pix_fmt = "yuv420p10le"
            stream.options = {
                "preset": spec.preset,
                "crf": str(spec.crf),
                # iPhone HLG: BT.2020 primaries and matrix, ARIB STD-B67 transfer, limited range.
                "x265-params": (
                    f"log-level=error:pools={threads}:frame-threads={threads}:"
                    "colorprim=bt2020:transfer=arib-std-b67:colormatrix=bt2020nc:range=limited"
                ),
            }
            cc = stream.codec_context
            cc.color_primaries = int(ColorPrimaries.BT2020)
            cc.color_trc = int(ColorTrc.ARIB_STD_B67)
            cc.colorspace = int(Colorspace.BT2020)
            cc.color_range = int(ColorRange.MPEG)
            stream.codec_tag = "hvc1"  # what Apple players (and iPhones) write for HEVC in MP4
        stream.width = spec.width
        stream.height = spec.height
        stream.time_base = TIME_BASE
        stream.codec_context.time_base = TIME_BASE
        if spec.rotation_deg or spec.mirrored:
            stream.set_display_rotation(spec.rotation_deg, hflip=spec.mirrored)
        return stream

    def write(self, rgb_display: np.ndarray, time_s: float) -> None:
        """Encode one frame given in display orientation as (H, W, 3) uint8 RGB, at ``time_s``."""
        want_w, want_h = self.spec.display_size
        if rgb_display.shape != (want_h, want_w, 3):
            raise VideoSpecError(
                f"{self.path}: frame {self._count} is {rgb_display.shape}, expected ({want_h}, {want_w}, 3)"
            )
        self.write_planar(PlanarFrame.from_rgb(rgb_display, self.spec.bit_depth), time_s)

    def write_planar(self, frame: PlanarFrame, time_s: float) -> None:
        """Encode one :class:`PlanarFrame` (display orientation, the writer's bit depth) at ``time_s``."""
        want_w, want_h = self.spec.display_size
        if (frame.width, frame.height, frame.bit_depth) != (want_w, want_h, self.spec.bit_depth):
            raise VideoSpecError(
                f"{self.path}: frame {self._count} is {frame.width}x{frame.height} at {frame.bit_depth} bit, "
                f"expected {want_w}x{want_h} at {self.spec.bit_depth} bit"
            )
        buf = frame.buf
        if self.spec.rotation_deg or self.spec.mirrored:
            # display = rot90(stored, rotation // 90), then mirrored (what ffmpeg's autorotate does), so
            # invert it here.
            k = -(self.spec.rotation_deg // 90)
            stored = PlanarFrame(self.spec.width, self.spec.height, frame.bit_depth)
            for dst, src in zip(stored.planes, frame.planes):
                dst[...] = np.rot90(src[:, ::-1] if self.spec.mirrored else src, k=k)
            buf = stored.buf
        fmt = "yuv420p10le" if self.spec.bit_depth > 8 else "yuv420p"
        av_frame = av.VideoFrame.from_ndarray(buf, format=fmt)
        if self.spec.codec == "hevc":
            av_frame.colorspace = int(Colorspace.BT2020)
        else:
            av_frame.colorspace = int(Colorspace.ITU709)
        av_frame.color_range = int(ColorRange.MPEG)
        av_frame.pts = int(round(time_s * TIME_BASE.denominator))
        av_frame.time_base = TIME_BASE
        for packet in self._stream.encode(av_frame):
            self._container.mux(packet)
        self._count += 1

    @property
    def frames_written(self) -> int:
        return self._count

    def close(self) -> None:
        """Flush the encoder and close the file."""
        if self._container is None:
            return
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None  # type: ignore[assignment]

    def abort(self) -> None:
        """Close without flushing (the caller discards the file)."""
        if self._container is not None:
            try:
                self._container.close()
            except Exception:  # the file is being thrown away; the original error matters
                log.debug("closing an aborted video raised", exc_info=True)
            self._container = None  # type: ignore[assignment]

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --- camera effects on frames -----------------------------------------------------------------------


def motion_blur_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """A normalised line kernel (odd square) of ``length_px`` at ``angle_deg``, centred (no net shift)."""
    size = int(math.ceil(length_px)) | 1
    ss = 4
    big = np.zeros((size * ss, size * ss), np.uint8)
    c = (size * ss - 1) / 2
    dx, dy = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    h = (length_px * ss - ss) / 2
    p0 = (int(round(c - h * dx)), int(round(c - h * dy)))
    p1 = (int(round(c + h * dx)), int(round(c + h * dy)))
    cv2.line(big, p0, p1, 255, thickness=ss, lineType=cv2.LINE_AA)
    k = cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    # Re-centre exactly: the blurred eye must stay where the truth says.
    ys, xs = np.mgrid[0:size, 0:size]
    total = float(k.sum())
    cx, cy = float((k * xs).sum()) / total, float((k * ys).sum()) / total
    shift = np.array([[1, 0, (size - 1) / 2 - cx], [0, 1, (size - 1) / 2 - cy]], np.float32)
    centred = np.asarray(cv2.warpAffine(k, shift, (size, size)), dtype=np.float32)
    return centred / centred.sum()


class SensorNoise:
    """Per-frame sensor noise: one padded noise field per plane, read at a random offset each frame.

    Drawing fresh Gaussian noise for every 4K frame would cost more than encoding it; shifted windows of
    one field look the same to any measurement of a single frame.
    """

    PAD = 16

    def __init__(self, w: int, h: int, bit_depth: int, sigma: float, rng: np.random.Generator):
        self.rng = rng
        self.top = (1 << bit_depth) - 1
        scale = 1 << (bit_depth - 8)
        dtype = np.int16 if bit_depth > 8 else np.int8
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        p = self.PAD
        self.fields = []
        for fw, fh, sd in ((w, h, sigma), (w // 2, h // 2, sigma / 2), (w // 2, h // 2, sigma / 2)):
            f = np.empty((fh + 2 * p, fw + 2 * p), dtype)
            cv2.randn(f, np.zeros(1), np.full(1, float(sd * scale)))
            self.fields.append(f)
        self.sigma = sigma

    def add_to(self, frame: PlanarFrame) -> None:
        if self.sigma <= 0:
            return
        depth = cv2.CV_16U if frame.bit_depth > 8 else cv2.CV_8U
        for plane, field in zip(frame.planes, self.fields):
            ox, oy = (int(v) for v in self.rng.integers(0, 2 * self.PAD, 2))
            h, w = plane.shape
            noisy = cv2.add(plane, field[oy : oy + h, ox : ox + w], dtype=depth)
            if frame.bit_depth > 8:
                noisy = np.minimum(noisy, self.top)
            plane[...] = noisy


def motion_blur_frame(frame: PlanarFrame, length_px: float, angle_deg: float) -> None:
    """Linear motion blur over the whole frame, in place; chroma planes get the half-size kernel."""
    k_full = motion_blur_kernel(length_px, angle_deg)
    k_half = motion_blur_kernel(max(1.0, length_px / 2), angle_deg)
    for plane, k in zip(frame.planes, (k_full, k_half, k_half)):
        plane[...] = cv2.filter2D(plane, -1, k, borderType=cv2.BORDER_REFLECT_101)
