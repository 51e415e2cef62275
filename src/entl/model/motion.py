"""Motion encoder: what the camera did between two frames, read from their pixels.

Under the stochastic motion profile a turn is 30° ± 2° and a step 0.25 ± 0.025 m, and the turns'
noise is most of dead reckoning's error. A 2° turn error moves the image by 2 px at 64×64,
which a 4×4 grid of VQ tokens blurs away. The encoder reads the RGB pair (I_{t-1}, I_t)
instead, with I_{t-1} first turned by the commanded rotation (for a pinhole camera a yaw is a
homography, K R K⁻¹, whatever the depth), so what is left to see is the residual motion: a few
pixels. A cost volume over the turn's residual measures it to a fraction of a degree, and a
small CNN reads what else the pair shows. A move is not warped (its image motion depends on
depth); a blocked move leaves the two frames equal.

Its output enters ENTL's previous-action slot (group C): a function of I_{t-1}, I_t and
a_{t-1}, all of which the pose head may see at t (DESIGN §5). Where there is no previous frame
the feature is zero.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from entl.model import tokens as tk

ROTATE_LEFT, ROTATE_RIGHT = 2, 3  # the action order of DESIGN §1
TURN_DEG = 30.0
FOV_DEG = 60.0  # the simulator's field of view, vertical = horizontal at square frames


def turn_grid(yaw_deg: torch.Tensor, height: int, width: int, fov_deg: float = FOV_DEG) -> torch.Tensor:
    """Sampling grids (B, H, W, 2) for ``F.grid_sample`` that show frame I_{t-1} as a camera
    turned left by ``yaw_deg`` (B,) since then would see it: pixel (u, v) of I_t looks along the
    ray K⁻¹(u, v, 1), which in I_{t-1}'s camera points further left by the yaw. Rays that
    I_{t-1} did not see sample outside [-1, 1] (zeros)."""
    t = math.tan(math.radians(fov_deg) / 2)
    xs = (torch.arange(width, dtype=torch.float32, device=yaw_deg.device) * 2 + 1) / width - 1
    ys = (torch.arange(height, dtype=torch.float32, device=yaw_deg.device) * 2 + 1) / height - 1
    x, y = xs[None, None, :] * t, ys[None, :, None] * t  # ray (x right, y down, z = 1 forward)
    psi = torch.deg2rad(yaw_deg.float())[:, None, None]
    c, s = psi.cos(), psi.sin()
    xo, zo = x * c - s, x * s + c  # the ray's bearing (right of the axis) drops by psi
    ahead = zo > 1e-6
    zs = torch.where(ahead, zo, torch.ones_like(zo))
    u = torch.where(ahead, xo / (zs * t), torch.full_like(xo, 2.0))
    v = torch.where(ahead, y / (zs * t), torch.full_like(xo, 2.0))
    return torch.stack(torch.broadcast_tensors(u, v), -1)


def commanded_yaw(prev_action: torch.Tensor) -> torch.Tensor:
    """The commanded turn of a_{t-1} in degrees (left positive; 0 for every other action)."""
    return ((prev_action == ROTATE_LEFT).float() - (prev_action == ROTATE_RIGHT).float()) * TURN_DEG


YAW_OFFSETS_DEG = tuple(range(-6, 7))  # ±3 standard deviations of a stochastic turn


def yaw_costs(prev: torch.Tensor, cur: torch.Tensor, yaw_deg: torch.Tensor) -> torch.Tensor:
    """How badly I_{t-1} turned by ``yaw_deg`` + δ matches I_t, for each δ of ``YAW_OFFSETS_DEG``.

    ``prev``/``cur`` (N, 3, H, W) float; returns (N, K) mean absolute differences over the
    pixels both frames see. A cost volume over the one motion that the commanded action does
    not fix: its minimum is where the turn really went, to a fraction of a degree.
    """
    N, C, H, W = prev.shape
    K = len(YAW_OFFSETS_DEG)
    offsets = torch.tensor(YAW_OFFSETS_DEG, dtype=torch.float32, device=prev.device)
    grid = turn_grid((yaw_deg.float()[:, None] + offsets).reshape(-1), H, W).to(prev.dtype)  # (N·K, H, W, 2)
    warped = F.grid_sample(prev.repeat_interleave(K, 0), grid, align_corners=False)
    seen = ((grid.abs() <= 1 - 1 / W).all(-1)).to(prev.dtype)  # fully inside the old frame
    diff = (warped - cur.repeat_interleave(K, 0)).abs().mean(1) * seen
    return (diff.sum((1, 2)) / seen.sum((1, 2)).clamp_min(1)).view(N, K)


def yaw_features(costs: torch.Tensor) -> torch.Tensor:
    """Cost volume (N, K) → (N, K + 1): the costs scaled to [0, 1] across δ, and the residual
    turn (in units of the largest δ) at the parabola through the minimum and its neighbours."""
    lo, hi = costs.min(1, keepdim=True).values, costs.max(1, keepdim=True).values
    scaled = (costs - lo) / (hi - lo).clamp_min(1e-6)
    K = costs.shape[1]
    i = costs.argmin(1).clamp(1, K - 2)
    c0, cm, cp = (costs.gather(1, (i + k)[:, None])[:, 0] for k in (0, -1, 1))
    curv = (cm - 2 * c0 + cp).clamp_min(1e-6)
    frac = (0.5 * (cm - cp) / curv).clamp(-1, 1)
    offsets = torch.tensor(YAW_OFFSETS_DEG, dtype=costs.dtype, device=costs.device)
    residual = (offsets[i] + frac * (offsets[1] - offsets[0])) / offsets[-1]
    return torch.cat([scaled, residual[:, None]], 1)


class MotionEncoder(nn.Module):
    """RGB pairs → one feature (D) per frame: ``encoder(rgb, prev_rgb, prev_action) -> (B, T, D)``.

    ``rgb`` and ``prev_rgb`` are (B, T, H, W, 3) uint8, ``prev_action`` (B, T) the action taken
    between them (``tk.NUM_ACTIONS`` where there is no previous frame). Two parts, summed:

    * the turn's cost volume (:func:`yaw_costs`, :func:`yaw_features`), mapped linearly to D:
      fixed arithmetic on the pixels, which reads a stochastic turn to about 0.1°; learning from
      the pose loss alone, a CNN had not found that after 1000 steps of the demo's recipe;
    * four stride-2 convolutions of ``channels`` × (1, 2, 4, 4) over the warped previous frame,
      the frame and their difference, pooled to 4×4, then a linear map to D: what else the pair
      shows (a blocked move, the length of a step).
    """

    def __init__(self, channels: int, d: int):
        super().__init__()
        c = channels
        self.net = nn.Sequential(
            nn.Conv2d(9, c, 4, 2, 1), nn.GELU(), nn.Conv2d(c, 2 * c, 4, 2, 1), nn.GELU(),
            nn.Conv2d(2 * c, 4 * c, 4, 2, 1), nn.GELU(), nn.Conv2d(4 * c, 4 * c, 3, 2, 1), nn.GELU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(4 * c * 16, d))
        self.cost_proj = nn.Linear(len(YAW_OFFSETS_DEG) + 1, d)

    def forward(self, rgb: torch.Tensor, prev_rgb: torch.Tensor, prev_action: torch.Tensor) -> torch.Tensor:
        B, T, H, W, _ = rgb.shape
        dtype = self.net[0].weight.dtype
        cur = rgb.reshape(B * T, H, W, 3).permute(0, 3, 1, 2).to(dtype) / 255 - 0.5
        prev = prev_rgb.reshape(B * T, H, W, 3).permute(0, 3, 1, 2).to(dtype) / 255 - 0.5
        yaw = commanded_yaw(prev_action.reshape(-1))
        # no parameters; fp32 for sub-degree costs (the meta device, which counts FLOPs, has no autocast)
        with torch.no_grad(), torch.autocast("cpu" if rgb.device.type == "meta" else rgb.device.type, enabled=False):
            costs = yaw_features(yaw_costs(prev.float(), cur.float(), yaw))
        grid = turn_grid(yaw, H, W).to(dtype)
        prev = F.grid_sample(prev, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        out = self.net(torch.cat([prev, cur, cur - prev], 1)) + self.cost_proj(costs.to(dtype))
        return out.view(B, T, -1) * (prev_action != tk.NUM_ACTIONS)[..., None]
