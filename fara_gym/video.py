"""Real-time video of an episode: a frame every k physics steps, k from a target fps.

Gymnasium's ``RecordVideo`` keeps a frame per ``step`` (here 1 ms): a 30 s episode is 30 000
frames, minutes of rendering, and the clip plays at ``render_fps``, not the arm's time.
``RealTimeVideo`` renders one frame every k = round(1 / (fps · dt)) physics steps and writes
the clip at 1 / (k · dt) frames per second (exactly 25 fps for the default, k = 40), so one
second of video is one simulated second. Needs ``render_mode="rgb_array"`` and the
``video`` extra (moviepy).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs

from fara_gym.validation import check_int, check_number


def check_video_support() -> None:
    """``ValueError`` naming the extra if moviepy is missing."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise ValueError("video needs the 'video' extra: pip install 'fara-gym[video]'") from None


class RealTimeVideo(gym.Wrapper, RecordConstructorArgs):
    """Record the first episode of ``env`` (a ``FaraAT2-v0`` env, or a wrapper of one that
    steps it once per call) to ``path`` (.mp4), written when the episode ends or on
    ``close()``. Later episodes are not recorded.

    Args:
        path: the mp4 file to write (its folder is created).
        fps: target frame rate [1/s]; the clip's rate is 1/(k·dt) with k = round(1/(fps·dt)).
        width, height: frame size [px]; 320 × 240 keeps a 30 s episode's 750 frames at a
            few seconds of PyBullet's tiny renderer.
    """

    def __init__(self, env: gym.Env, path: str | Path, fps: float = 25.0, width: int = 320,
                 height: int = 240) -> None:
        RecordConstructorArgs.__init__(self, path=str(path), fps=fps, width=width, height=height)
        gym.Wrapper.__init__(self, env)
        if env.unwrapped.render_mode != "rgb_array":
            raise ValueError("RealTimeVideo needs an env made with render_mode='rgb_array', "
                             f"got render_mode={env.unwrapped.render_mode!r}")
        check_video_support()
        dt = float(env.unwrapped.dt)
        fps = check_number("fps", fps, 0.0, 1.0 / dt, low_open=True)
        width, height = check_int("width", width, 16, 4096), check_int("height", height, 16, 4096)
        self.path = Path(path)
        self.every = max(1, round(1.0 / (fps * dt)))  # physics steps per frame
        self.fps = 1.0 / (self.every * dt)  # the clip's rate: real time
        self.env.unwrapped.render_width, self.env.unwrapped.render_height = width, height
        self.frames: list[np.ndarray] = []
        self._recording = False
        self._done = False
        self._steps = 0

    def reset(self, **kwargs: Any):
        out = self.env.reset(**kwargs)
        if not self._done:
            self.frames, self._steps, self._recording = [self.env.render()], 0, True
        return out

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._recording:
            self._steps += 1
            if self._steps % self.every == 0:
                self.frames.append(self.env.render())
            if terminated or truncated:
                self.save()
        return obs, reward, terminated, truncated, info

    def save(self) -> Path | None:
        """Write the frames so far (if any) and stop recording; returns the path."""
        if not self._recording:
            return None
        self._recording, self._done = False, True
        from moviepy import ImageSequenceClip

        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".tmp_{self.path.stem}.mp4")
        clip = ImageSequenceClip(self.frames, fps=self.fps)
        clip.write_videofile(str(tmp), codec="libx264", audio=False, logger=None)
        clip.close()
        tmp.replace(self.path)  # a kill leaves no torn mp4 under the final name
        self.frames = []
        return self.path

    def close(self) -> None:
        self.save()
        super().close()
