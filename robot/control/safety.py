"""Safety checks of the control loop: what counts as a fault and what the loop does about it.

The controller never sends a command that skips :func:`robot.kinematics.project_command`;
these helpers decide *before* that whether the step's inputs can be trusted:

* network outputs NaN / inf / huge → this step uses J_phy only (event ``net_invalid``);
* J_fused non-finite or cond(J) > cond_max → J_phy (event ``jacobian_singular``); a
  non-finite J_phy or Δq → hold (event ``hold``);
* the newest frame older than ``stale_ms`` (camera stream stopped) → hold (event
  ``camera_stale`` once, ``camera_resumed`` when frames come back);
* unseen nodes are filled from the filled proximal node chained with the PCC local pose;
  more than ``max_missing_nodes`` unseen → event ``vision_missing`` (once, until recovered);
  fewer than ``min_seen_nodes`` of nodes 1..N seen → hold (nothing to close the loop on).
  (Short robots, e.g. q = 10 at the gating start, overlap their tags: only a few are seen.)
* a frame whose nodes jump more than ``max_pose_jump_mm`` from the last accepted one is
  rejected (event ``vision_jump``) and the last good frame is kept.
"""

from __future__ import annotations

import numpy as np

from robot.control.config import SafetyConfig
from robot.kinematics import compose_local_poses


def net_output_ok(dx: np.ndarray, jac: np.ndarray, cfg: SafetyConfig) -> bool:
    """True when the network's increment and Jacobian are finite and of plausible size."""
    return bool(
        np.all(np.isfinite(dx))
        and np.all(np.isfinite(jac))
        and np.max(np.abs(dx), initial=0.0) <= cfg.max_net_dx_mm
        and np.max(np.abs(jac), initial=0.0) <= cfg.max_jnet_abs
    )


def jacobian_ok(jac: np.ndarray, cfg: SafetyConfig) -> tuple[bool, float]:
    """(usable, condition number) of a square position Jacobian."""
    if not np.all(np.isfinite(jac)):
        return False, float("inf")
    s = np.linalg.svd(jac, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return cond <= cfg.cond_max, cond


def fill_poses(poses: np.ndarray, pcc_local: np.ndarray) -> tuple[np.ndarray, int]:
    """Fill unseen nodes: node k = (filled node k−1) ∘ PCC local pose k; unseen headings likewise.

    poses (N+1, 3) with NaN where unknown (node 0 is the base; an unseen base is the origin);
    pcc_local (N, 3) PCC local poses at the current command. Returns (filled poses, number
    of nodes 1..N whose position was unseen).
    """
    out = np.array(poses, dtype=np.float64, copy=True)
    n = out.shape[0] - 1
    if not np.all(np.isfinite(out[0])):
        out[0] = np.where(np.isfinite(out[0]), out[0], 0.0)
    missing = 0
    for k in range(1, n + 1):
        pos_ok = bool(np.all(np.isfinite(out[k, :2])))
        if pos_ok and np.isfinite(out[k, 2]):
            continue
        chained = compose_local_poses(pcc_local[k - 1 : k], base=out[k - 1])[1]
        if pos_ok:
            out[k, 2] = chained[2]
        else:
            missing += 1
            out[k] = chained
    return out, missing
