"""The Pillow texture loader feeds OpenGL what MiniWorld's own loader did, so frames do not change."""

import subprocess
import sys
from pathlib import Path

import numpy as np

import entl.envs.world  # noqa: F401  (imports MiniWorld headless and installs the loader)
from entl.envs.textures import rgba_rows_bottom_up


def _texture(name: str) -> Path:
    import miniworld

    return Path(miniworld.__file__).parent / "textures" / f"{name}.png"


def test_pixels_match_pyglets_decoding_for_rgb_rgba_and_palette_files():
    import pyglet

    # the three kinds of file MiniWorld ships: RGB, RGBA (alpha kept) and palette (PIL mode P)
    for name, mode in (("cardboard_1", "RGB"), ("lava_1", "RGBA"), ("water_3", "P")):
        from PIL import Image

        with Image.open(_texture(name)) as im:
            assert im.mode == mode
        img = pyglet.image.load(str(_texture(name)))
        ref = np.frombuffer(img.get_image_data().get_data("RGBA", img.width * 4), np.uint8)
        data, w, h = rgba_rows_bottom_up(_texture(name))
        assert (w, h) == (img.width, img.height)
        got = np.frombuffer(data, np.uint8).reshape(h, w, 4)
        ref = ref.reshape(h, w, 4)
        # MiniWorld uploads as GL_RGB, so only colour reaches the frame; for RGB files pyglet 1.5
        # fills alpha with a copy of red, Pillow with 255
        channels = 4 if mode == "RGBA" else 3
        assert np.array_equal(got[..., :channels], ref[..., :channels]), name
        assert got[..., :3].std() > 5  # a real image, not a blank that would match anything


_FRAMES = """
import sys, numpy as np
import entl.envs.textures as t
if sys.argv[1] == "pyglet":
    t.install = lambda opengl: None  # keep MiniWorld's own loader
from entl.envs.tasks import make_env, episode_seed
env = make_env("pointnav", split="val", seed=None, resolution=64)
frames = []
for i in range(2):
    obs, _ = env.reset(seed=episode_seed("val", 0, i))
    frames.append(obs["rgb"])
    for a in (0, 1, 2, 2, 2):
        frames.append(env.step(a)[0]["rgb"])
np.save(sys.argv[2], np.stack(frames))
from miniworld.opengl import Texture
print("pillow" if getattr(Texture.load, "_entl_pillow", False) else "pyglet")  # the loader that ran
"""


def test_rendered_frames_are_bit_identical_to_miniworlds_loader(tmp_path):
    out = {}
    for loader in ("pyglet", "pillow"):
        out[loader] = tmp_path / f"{loader}.npy"
        run = subprocess.run([sys.executable, "-c", _FRAMES, loader, str(out[loader])], check=True,
                             capture_output=True, text=True)
        assert run.stdout.split()[-1] == loader
    a, b = np.load(out["pyglet"]), np.load(out["pillow"])
    assert a.shape == (12, 64, 64, 3)
    assert np.array_equal(a, b)
    assert a.std() > 10


def test_bench_sim_times_a_fresh_processs_first_env():
    from entl.envs.bench import first_env_seconds

    assert 0 < first_env_seconds() < 120  # the snippet runs in its own interpreter and reports
