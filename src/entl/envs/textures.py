"""MiniWorld's textures, decoded with Pillow instead of pyglet's pure-Python pixel conversion.

MiniWorld loads each texture file through ``pyglet.image.load(...).get_data("RGBA", ...)``.
Its PNGs are mostly RGB, and pyglet 1.5 turns RGB into RGBA with a regular-expression
substitution per pixel: about 1.6 s per 512x512 file on one core, paid again in every process
that builds a world (every ``entl eval``, every collection worker, every test). Pillow does the
same decoding in milliseconds. The GL upload below is MiniWorld's own (``Texture.load``), fed
the same bytes (RGBA rows bottom-up, pyglet's positive pitch), so the rendered frames are
bit-identical; a test checks that against the original loader.

Recoloured textures (appearance randomization, ``entl.envs.house.randomize_appearance``): a
texture named ``"brick_wall~3"`` is MiniWorld's ``brick_wall`` with recolouring 3 of
``RECOLOURS``: a fixed rotation of its hue, scaling of its saturation and brightness, and a tint.
"""

from __future__ import annotations

import os

import numpy as np


def rgba_rows_bottom_up(path) -> tuple[bytes, int, int]:
    """The file's pixels as RGBA bytes, last image row first (what OpenGL reads as row 0)."""
    from PIL import Image

    with Image.open(path) as im:
        rgba = np.asarray(im.convert("RGBA"))
    h, w = rgba.shape[:2]
    return np.ascontiguousarray(rgba[::-1]).tobytes(), w, h


RECOLOURS = 12  # recolourings 1..RECOLOURS of each texture (0: the texture as it is)


def recolour_params(k: int) -> tuple[float, float, float, tuple[float, float, float]]:
    """(hue shift in turns, saturation scale, brightness scale, RGB tint) of recolouring ``k``:
    fixed by ``k``. The tint colours the grey textures, which a hue shift leaves grey."""
    if not 1 <= k <= RECOLOURS:
        raise ValueError(f"recolouring {k} outside 1..{RECOLOURS}")
    rng = np.random.default_rng([k, 0xC010])
    hue, sat, val = float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.4, 1.4)), float(rng.uniform(0.6, 1.25))
    return hue, sat, val, tuple(float(t) for t in rng.uniform(0.75, 1.25, 3))


def recolour(rgba: np.ndarray, k: int) -> np.ndarray:
    """``rgba`` (H, W, 4) uint8 with recolouring ``k`` applied to its colour (alpha kept): hue,
    saturation and brightness in HSV, then the tint, channel by channel."""
    from skimage.color import hsv2rgb, rgb2hsv

    hue, sat, val, tint = recolour_params(k)
    hsv = rgb2hsv(rgba[..., :3])
    hsv[..., 0] = (hsv[..., 0] + hue) % 1.0
    hsv[..., 1] = np.clip(hsv[..., 1] * sat, 0.0, 1.0)
    hsv[..., 2] = np.clip(hsv[..., 2] * val, 0.0, 1.0)
    out = rgba.copy()
    out[..., :3] = np.round(np.clip(hsv2rgb(hsv) * np.asarray(tint), 0.0, 1.0) * 255).astype(np.uint8)
    return out


def split_name(tex_name: str) -> tuple[str, int]:
    """``"brick_wall~3"`` → ``("brick_wall", 3)``; a plain name → ``(name, 0)``."""
    base, _, k = tex_name.partition("~")
    return base, int(k) if k else 0


def install(opengl) -> None:
    """Replace ``miniworld.opengl.Texture.load`` by a Pillow-decoding one, and teach
    ``Texture.get`` recoloured names (idempotent)."""
    texture = opengl.Texture
    if getattr(texture.load, "_entl_pillow", False):
        return
    import pyglet
    from pyglet import gl

    def upload(data: bytes, w: int, h: int):
        img = pyglet.image.ImageData(w, h, "RGBA", data, pitch=w * 4)
        tex = img.get_texture()
        gl.glEnable(tex.target)
        gl.glBindTexture(tex.target, tex.id)
        gl.glTexImage2D(gl.GL_TEXTURE_2D, 0, gl.GL_RGB, w, h, 0, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, data)
        gl.glHint(gl.GL_GENERATE_MIPMAP_HINT, gl.GL_NICEST)
        gl.glGenerateMipmap(gl.GL_TEXTURE_2D)
        gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MAG_FILTER, gl.GL_LINEAR)
        gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MIN_FILTER, gl.GL_LINEAR_MIPMAP_LINEAR)
        gl.glBindTexture(gl.GL_TEXTURE_2D, 0)
        return tex

    def load(cls, tex_path):
        return upload(*rgba_rows_bottom_up(tex_path))

    plain_get = texture.get

    def get(cls, tex_name, rng=None):
        base, k = split_name(tex_name)
        if not k:
            return plain_get(tex_name, rng)
        paths = []  # the base texture's files, chosen among as MiniWorld's Texture.get does
        for i in range(1, 10):
            path = opengl.get_file_path("textures", f"{base}_{i}", "png")
            if not os.path.exists(path):
                break
            paths.append(path)
        if not paths:
            raise ValueError(f"no MiniWorld texture named {base!r} (in {tex_name!r})")
        path = paths[int(rng.integers(0, len(paths)))] if rng else paths[0]
        key = f"{path}~{k}"
        if key not in cls.tex_cache:
            data, w, h = rgba_rows_bottom_up(path)
            rgba = recolour(np.frombuffer(data, np.uint8).reshape(h, w, 4), k)
            cls.tex_cache[key] = cls(upload(rgba.tobytes(), w, h), tex_name)
        return cls.tex_cache[key]

    load._entl_pillow = True
    texture.load = classmethod(load)
    texture.get = classmethod(get)


__all__ = ["RECOLOURS", "install", "recolour", "recolour_params", "rgba_rows_bottom_up", "split_name"]
