"""The encoding of the previews' frames: GIF through Pillow (a fast palette, exact average rate), MP4 through
ffmpeg (checked complete, since ffmpeg reports a failed write only on its stderr), PNG; written atomically, an
OSError becoming the one-line write error naming the file."""

from __future__ import annotations

import numpy as np

from kinetween.errors import write_error
from kinetween.fileio import atomic_path


def _write_frames(out_path, ext: str, frames: list[np.ndarray], fps: float) -> None:
    try:
        _write_frames_to(out_path, ext, frames, fps)
    except OSError as err:
        raise write_error(out_path, err) from None


def _write_frames_to(out_path, ext: str, frames: list[np.ndarray], fps: float) -> None:
    import imageio.v3 as iio

    with atomic_path(out_path, suffix=ext) as tmp:  # the writers go by the suffix
        tmp = str(tmp)
        if ext == ".gif":
            _write_gif(tmp, frames, fps)
        elif ext == ".mp4":
            # "veryfast" halves the encode time of the default preset; line drawings compress well either way.
            iio.imwrite(tmp, np.stack(frames), extension=".mp4", plugin="FFMPEG", fps=fps, codec="libx264",
                        pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="quiet",
                        output_params=["-preset", "veryfast"])
            _check_mp4(tmp)  # ffmpeg reports a failed write (a full disk) only on its own stderr
        else:
            from PIL import Image

            with open(tmp, "wb") as f:  # (our own file: a failed close is our error, not a warning at exit)
                Image.fromarray(frames[0]).save(f, format="PNG")


def _check_mp4(path) -> None:
    """The file is a complete MP4: its top-level boxes span it exactly and include the movie header ('moov', which
    ffmpeg writes last). Raises OSError (ENOSPC when the disk is full) otherwise."""
    import errno
    import os

    size = os.path.getsize(path)
    seen, pos = set(), 0
    with open(path, "rb") as f:
        while pos < size:
            f.seek(pos)
            head = f.read(16)
            if len(head) < 8:
                break
            n, kind = int.from_bytes(head[:4], "big"), head[4:8]
            if n == 1 and len(head) == 16:
                n = int.from_bytes(head[8:16], "big")
            elif n == 0:
                n = size - pos
            if n < 8:
                break
            seen.add(kind)
            pos += n
    if pos != size or b"moov" not in seen or b"mdat" not in seen:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)))
        if st.f_bavail * st.f_frsize < (1 << 20):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        raise OSError(errno.EIO, "the MP4 encoder did not finish the file", str(path))


def _write_gif(path, frames: list[np.ndarray], fps: float) -> None:
    """GIF through Pillow (imageio's own GIF backend) with a fast per-frame octree palette: Pillow's default
    median-cut quantisation took more than half of the render time.

    GIF stores delays in centiseconds; rounding the cumulative times keeps the average rate exact (15 fps ->
    70, 60, 70 ms ...). Pillow merges identical consecutive frames; every frame carries its frame number, so
    none are identical."""
    from PIL import Image

    ims = [Image.fromarray(f).quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
           for f in frames]
    ends = np.round(np.arange(1, len(ims) + 1) * 100.0 / fps)
    delays = (np.diff(ends, prepend=0) * 10).astype(int).tolist()
    ims[0].save(path, format="GIF", save_all=True, append_images=ims[1:], duration=delays, loop=0,
                optimize=False)
