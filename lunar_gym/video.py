"""Episode videos through Gymnasium's ``RecordVideo`` (the ``video`` extra: moviepy, with
imageio-ffmpeg's ffmpeg).

An env made with ``render_mode="rgb_array"`` draws each state as a frame (the trajectory against
the family in three projections, :mod:`lunar_gym.envs.render`); :func:`record` wraps it in
``gymnasium.wrappers.RecordVideo``, which writes each recorded episode as an mp4 at the env's
``render_fps`` (10 frames a second: 20 decisions per revolution make 2 s of video per revolution).
``lunar-gym simulate --video OUT.mp4`` records its episode, ``lunar-gym evaluate --video DIR`` the
first episodes of each policy. Rendering costs more than flying (a frame is a matplotlib drawing,
about 0.05 s on an idle core), so a recorded episode is slower than the same episode unrecorded;
the rollout itself is the same, bit for bit (rendering reads the state, it never writes it).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

__all__ = ["record", "finish", "slug", "recording_to"]


def _record_video():
    try:
        import moviepy  # noqa: F401
        from gymnasium.wrappers import RecordVideo
    except ImportError:
        raise RuntimeError(
            "videos need the video extra (moviepy and imageio-ffmpeg): "
            "pip install 'lunar-gym[video]'"
        ) from None
    return RecordVideo


def slug(text: str) -> str:
    """``text`` as a file name's stem: runs of characters other than letters, digits, ``.``, ``-``
    and ``_`` become ``_`` (``nmpc:fixed_chi,r=0.1`` -> ``nmpc_fixed_chi_r=0.1`` keeps ``=``)."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).strip("_") or "video"


def record(env, folder, name: str, episodes: int = 1):
    """``env`` (made with ``render_mode="rgb_array"``) wrapped to record its first ``episodes``
    episodes into ``folder`` as ``NAME-episode-K.mp4`` (K from 0); call :func:`finish` after the
    last one to write it (RecordVideo writes an episode when the next begins or it is closed).
    The folder is made if need be (RecordVideo's warning that it exists is silenced: videos of
    other names may share it)."""
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(
            f"recording needs an env made with render_mode='rgb_array', got {env.render_mode!r}"
        )
    record_video = _record_video()
    Path(folder).mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return record_video(env, video_folder=str(folder), name_prefix=name,
                            episode_trigger=lambda k: k < episodes)  # fmt: skip


def finish(recorder) -> None:
    """Write the episode ``recorder`` (from :func:`record`) is recording, without closing the env."""
    if recorder.recording:
        recorder.stop_recording()


@contextlib.contextmanager
def recording_to(env, path):
    """``env`` (``render_mode="rgb_array"``) recording its first episode, which is written to
    ``path`` (an mp4; its folder made if need be) when the block ends without an error; the
    recording goes through a temporary folder beside ``path``, removed at the end."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".{path.stem}-", dir=path.parent))
    try:
        recorder = record(env, folder, "video")
        yield recorder
        finish(recorder)
        shutil.move(os.fspath(folder / "video-episode-0.mp4"), os.fspath(path))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
