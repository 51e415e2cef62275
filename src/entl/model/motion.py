"""Motion encoder: what the camera did between two frames, read from their pixels.

Under the stochastic motion profile a turn is 30° ± 2° and a step 0.25 ± 0.025 m, and the turns'
noise is most of dead reckoning's error. A 2° turn error moves the image by 2 px at 64×64,
which a 4×4 grid of VQ tokens blurs away. This small CNN reads the RGB pair (I_{t-1}, I_t)
instead, with I_{t-1} first turned by the commanded rotation (for a pinhole camera a yaw is a
homography, K R K⁻¹, whatever the depth), so what is left to see is the residual motion: a few
pixels, within reach of its first convolutions. A move is not warped (its image motion depends
on depth); a blocked move leaves the two frames equal.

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


class MotionEncoder(nn.Module):
    """RGB pairs → one feature (D) per frame: ``encoder(rgb, prev_rgb, prev_action) -> (B, T, D)``.

    ``rgb`` and ``prev_rgb`` are (B, T, H, W, 3) uint8, ``prev_action`` (B, T) the action taken
    between them (``tk.NUM_ACTIONS`` where there is no previous frame). Four stride-2
    convolutions of ``channels`` × (1, 2, 4, 4) over the warped previous frame, the frame and
    their difference, pooled to 4×4, then a linear map to D.
    """

    def __init__(self, channels: int, d: int):
        super().__init__()
        c = channels
        self.net = nn.Sequential(
            nn.Conv2d(9, c, 4, 2, 1), nn.GELU(), nn.Conv2d(c, 2 * c, 4, 2, 1), nn.GELU(),
            nn.Conv2d(2 * c, 4 * c, 4, 2, 1), nn.GELU(), nn.Conv2d(4 * c, 4 * c, 3, 2, 1), nn.GELU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(4 * c * 16, d))

    def forward(self, rgb: torch.Tensor, prev_rgb: torch.Tensor, prev_action: torch.Tensor) -> torch.Tensor:
        B, T, H, W, _ = rgb.shape
        dtype = self.net[0].weight.dtype
        cur = rgb.reshape(B * T, H, W, 3).permute(0, 3, 1, 2).to(dtype) / 255 - 0.5
        prev = prev_rgb.reshape(B * T, H, W, 3).permute(0, 3, 1, 2).to(dtype) / 255 - 0.5
        grid = turn_grid(commanded_yaw(prev_action.reshape(-1)), H, W).to(dtype)
        prev = F.grid_sample(prev, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        out = self.net(torch.cat([prev, cur, cur - prev], 1)).view(B, T, -1)
        return out * (prev_action != tk.NUM_ACTIONS)[..., None]
