"""A short animation of one tracking run seen by the twin's overhead camera, target overlaid.

Frames come from :class:`robot.sim.camera.CameraRenderer` (the same renderer the twin's
sessions use) fed with the run's node poses; the target shape is projected with the
renderer's own camera model (:meth:`CameraRenderer.project`) and drawn on top, with the
step and e(t). When the renderer cannot be built (no params, or a segment count that does
not match ``camera.node_tag_ids``), a plain top view drawn with matplotlib is used instead and
the caller is told which.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from PIL import Image, ImageDraw, ImageFont

from robot.io import atomic_path
from robot.reports.config import AnimationConfig
from robot.reports.inputs import ReportInputs, n_nodes, node_xy, runs, target_xy

if TYPE_CHECKING:
    from robot.params import Params

_TARGET_RGB = (230, 40, 40)
_TEXT_RGB = (255, 255, 0)


@dataclasses.dataclass
class AnimationResult:
    path: Path
    frames: int
    source: str  # "twin camera" or "matplotlib top view"
    run: str  # which run (controller/level/target/seed)
    note: str = ""


def pick_run(inp: ReportInputs, cfg: AnimationConfig) -> tuple[tuple[Any, ...], pd.DataFrame]:
    """The run named by ``report.animation`` (by index among the level's targets)."""
    found = runs(inp.trajectories, experiment=cfg.experiment, controller=cfg.controller,
                 level=cfg.level if cfg.experiment == "tracking" else None)
    if not found:
        raise LookupError(f"no {cfg.experiment} trajectory for {cfg.controller}/{cfg.level}")
    targets = sorted({k[3] for k, _ in found})
    tid = targets[min(cfg.target, len(targets) - 1)]
    cands = [(k, d) for k, d in found if k[3] == tid and (cfg.seed is None or k[4] == cfg.seed)]
    return cands[0] if cands else found[0]


def _renderer(p: Params | None, n_segments: int, clean: bool) -> Any:
    """The twin's renderer from ``p.camera`` and ``p.sim.camera``; ``clean`` turns sensor noise and
    flicker off (GIFs compress)."""
    # cv2 (the renderer): loaded only to animate; an ImportError falls back to the top view (animate)
    from robot.sim.camera import CameraRenderer

    if p is None:
        raise ValueError("no params")
    sim_cam = p.sim.camera
    if clean:
        sim_cam = dataclasses.replace(sim_cam, noise=False, brightness=False)
    return CameraRenderer(p.camera, sim_cam, n_segments, seed=0)


def _frame_indices(T: int, cfg: AnimationConfig) -> np.ndarray:
    idx = np.arange(0, T, max(1, cfg.stride))
    if len(idx) > cfg.max_frames:
        idx = np.linspace(0, T - 1, cfg.max_frames).round().astype(int)
    if idx[-1] != T - 1:
        idx = np.append(idx, T - 1)
    return idx


def _obstacle(df: pd.DataFrame, i: int) -> tuple[float, float, float] | None:
    if all(c in df.columns for c in ("obs_x", "obs_y", "obs_r")):
        o = df[["obs_x", "obs_y", "obs_r"]].iloc[i].to_numpy(float)
        if np.isfinite(o).all():
            return (float(o[0]), float(o[1]), float(o[2]))
    return None


def _font(size: int) -> Any:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _crop_box(renderer: Any, pts_mm: np.ndarray, width: int, height: int, margin_px: int = 90) -> tuple[int, ...]:
    px = renderer.project(pts_mm[np.isfinite(pts_mm).all(1)])
    lo = np.clip(np.floor(px.min(0)) - margin_px, 0, None)
    hi = np.minimum(np.ceil(px.max(0)) + margin_px, [width, height])
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def camera_frames(df: pd.DataFrame, renderer: Any, idx: np.ndarray, width_px: int) -> list[Image.Image]:
    """Rendered camera frames of the run, cropped to the robot, with the target shape overlaid (RGB)."""
    n = n_nodes(df)
    poses = np.stack([df[[f"{a}_{k}" for a in ("x", "y", "th")]].to_numpy(float) for k in range(n)], 1)
    tgt = target_xy(df)
    steps = df["step"].to_numpy()
    e = df["e_mm"].to_numpy(float) if "e_mm" in df.columns else np.full(len(df), np.nan)
    every = poses[:, :, :2].reshape(-1, 2) if tgt is None else np.vstack([poses[:, :, :2].reshape(-1, 2),
                                                                         tgt.reshape(-1, 2)])
    box = _crop_box(renderer, every, renderer.width, renderer.height)
    font = _font(max(10, width_px // 30))
    out = []
    for i in idx:
        gray = renderer.render(poses[i], _obstacle(df, i), int(steps[i]) * 20_000_000)
        img = Image.fromarray(np.asarray(gray)).convert("RGB")
        draw = ImageDraw.Draw(img)
        if tgt is not None:
            px = renderer.project(np.vstack([poses[i, :1, :2], tgt[i]]))
            draw.line([tuple(p) for p in px], fill=_TARGET_RGB, width=2)
            for p in px[1:]:
                draw.ellipse([p[0] - 9, p[1] - 9, p[0] + 9, p[1] + 9], outline=_TARGET_RGB, width=2)
        img = img.crop(box)
        h = max(1, round(img.height * width_px / img.width))
        img = img.resize((width_px, h), Image.LANCZOS)
        draw = ImageDraw.Draw(img)
        text = f"step {steps[i]}  e(t) = {e[i]:.2f} mm  (target: red)"
        tb = draw.textbbox((6, 4), text, font=font)
        draw.rectangle([0, 0, tb[2] + 6, tb[3] + 4], fill=(0, 0, 0))
        draw.text((6, 4), text, fill=_TEXT_RGB, font=font)
        out.append(img)
    return out


def topview_frames(df: pd.DataFrame, idx: np.ndarray, dpi: int = 100) -> list[Image.Image]:
    """Fallback: matplotlib top view of the robot and target per frame."""
    import matplotlib  # matplotlib: heavy, only for this fallback

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # pyplot: once the Agg backend is chosen

    nodes = node_xy(df)
    tgt = target_xy(df)
    steps = df["step"].to_numpy()
    e = df["e_mm"].to_numpy(float) if "e_mm" in df.columns else np.full(len(df), np.nan)
    allxy = nodes.reshape(-1, 2) if tgt is None else np.vstack([nodes.reshape(-1, 2), tgt.reshape(-1, 2)])
    lo, hi = np.nanmin(allxy, 0) - 30, np.nanmax(allxy, 0) + 30
    out = []
    fig, ax = plt.subplots(figsize=(4, 4), dpi=dpi)
    for i in idx:
        ax.clear()
        if tgt is not None:
            t = np.vstack([nodes[i, :1], tgt[i]])
            ax.plot(t[:, 0], t[:, 1], "o-", color="tab:red", lw=2, alpha=0.6, label="target")
        ax.plot(nodes[i, :, 0], nodes[i, :, 1], "o-", color="k", lw=1.5, label="robot")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"step {steps[i]}, e(t) = {e[i]:.2f} mm")
        ax.legend(loc="lower right", fontsize=7)
        fig.canvas.draw()
        out.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()))
    plt.close(fig)
    return out


def write_animation(frames: list[Image.Image], path: Path, fps: float) -> Path:
    """GIF (PIL) or MP4 (OpenCV ``mp4v``) by the path's suffix, atomically."""
    if not frames:
        raise ValueError("no frames to animate")
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            pal = [f.convert("P", palette=Image.ADAPTIVE, colors=128) for f in frames]
            pal[0].save(tmp, format="GIF", save_all=True, append_images=pal[1:], duration=int(1000 / fps), loop=0,
                        optimize=True)
        else:
            import cv2  # cv2: heavy, only for an mp4

            w, h = frames[0].size
            vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            for f in frames:
                vw.write(cv2.cvtColor(np.asarray(f), cv2.COLOR_RGB2BGR))
            vw.release()
    return path


def animate(inp: ReportInputs, cfg: AnimationConfig, out_dir: Path, p: Params | None) -> AnimationResult:
    """Animate the configured run into ``out_dir``/animation.<format> (a fixed name: a declared DVC out),
    from the twin's camera built from ``p`` (None: the matplotlib top view)."""
    key, df = pick_run(inp, cfg)
    df = df.reset_index(drop=True)
    idx = _frame_indices(len(df), cfg)
    n_seg = n_nodes(df) - 1
    label = f"{key[1]} / {key[2] or key[0]} / target {key[3]} / seed {key[4]}"
    note = ""
    try:
        renderer = _renderer(p, n_seg, cfg.clean)
        frames = camera_frames(df, renderer, idx, cfg.width_px)
        source = "twin camera"
    except (ImportError, ValueError, KeyError, AttributeError, TypeError) as e:
        frames = topview_frames(df, idx)
        source, note = "matplotlib top view", f"twin camera renderer unavailable ({type(e).__name__}: {e})"
    name = f"animation.{cfg.format}"
    path = write_animation(frames, Path(out_dir) / name, cfg.fps)
    return AnimationResult(path, len(frames), source, label, note)
