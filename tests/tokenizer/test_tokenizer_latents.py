"""The tokenizer as a frame encoder: latents before quantization, their view, and ENTL on them."""

import numpy as np
import pytest
import torch

from entl.errors import EntlError
from entl.tokenizer.view import load_view, view_dir, write_view


def test_latents_are_the_encoders_output_and_code_latents_decode_like_tokens(tok, dataset):
    from entl.data import Dataset
    from entl.tokenizer.model import to_model_input

    rgb = Dataset(dataset).rgb(0, 6)
    z = tok.latents(rgb)
    assert z.shape == (6, 4, 4, 16) and z.dtype == torch.float32
    with torch.no_grad():
        ref = tok.model.encoder(to_model_input(torch.as_tensor(rgb))).permute(0, 2, 3, 1)
    assert torch.allclose(z, ref, atol=1e-6)
    tokens = tok.encode(rgb)
    q = tok.code_latents(tokens)  # the codebook vectors the decoder turns into frames
    assert q.shape == z.shape and not torch.allclose(q, z)
    with torch.no_grad():
        x = tok.model.decoder(q.permute(0, 3, 1, 2))
    assert torch.allclose(x, tok.model.decode(tokens), atol=1e-5)
    with pytest.raises(ValueError, match="uint8 frames"):
        tok.latents(rgb.astype(np.float32))


def test_latents_view_is_written_beside_the_tokens_and_a_missing_one_says_how(ds_copy, tok):
    from entl.data import Dataset

    with pytest.raises(EntlError, match="--latents"):
        load_view(ds_copy, tok.hash, "latents")
    path = write_view(ds_copy, tok, kind="latents")
    assert path == view_dir(ds_copy, tok.hash, "latents") and path.name == f"latents-{tok.hash[:16]}"
    lat = load_view(ds_copy, tok.hash, "latents")
    ds = Dataset(ds_copy)
    assert lat.dtype == np.float16 and lat.shape == (ds.frames, 4, 4, 16)
    np.testing.assert_allclose(lat[30:40], tok.latents(ds.rgb(30, 40)).numpy(), rtol=2e-3, atol=2e-3)
    with pytest.raises(EntlError, match="no tokenized view"):  # the tokens view is a separate one
        load_view(ds_copy, tok.hash)


def test_entl_trains_on_latents_and_its_agent_streams_them(ds_copy, trained, tmp_path, capsys):
    from entl.agent import Agent
    from entl.cli import main
    from entl.data import Dataset
    from entl.model import tokens as tk
    from entl.train.trainer import TrainConfig, train

    assert main(["tokenizer", "encode", "--tokenizer", str(trained), "--data", str(ds_copy), "--latents"]) == 0
    assert "latents-" in capsys.readouterr().out
    run = tmp_path / "run"
    cfg = TrainConfig(data=str(ds_copy), out=str(run), tokenizer=str(trained), frame_input="latents",
                      val_data=str(ds_copy), model={"d_model": 32, "n_heads": 2}, window=4, steps=3, batch_size=2,
                      warmup=1, val_every=2, val_windows=4, quiet=True)
    train(cfg)
    assert any('"split": "val"' in ln for ln in (run / "metrics.jsonl").read_text().splitlines())
    agent = Agent.from_checkpoint(run)
    assert agent.policy.model.config.frame_features == 16
    rgb = Dataset(ds_copy).rgb(0, 6)
    agent.reset(np.array([1.0, 0.5]))
    for f in rgb:
        agent.act(f)
    policy = agent.policy
    assert torch.allclose(policy.history[-1]["features"], agent.frame_features(rgb[-1:])[0], atol=1e-5)
    ref = policy.recompute()
    assert torch.allclose(ref["action"], policy.last["action_logits"], atol=1e-4)
    assert torch.allclose(ref["frame"], policy.next_frame_logits(), atol=1e-4)
    # a predicted frame, known by its tokens only, enters as its codebook vectors
    policy.step(policy.next_frame_tokens(), tk.pose_tokens(np.zeros((1, 3)))[0], 0)
    assert policy.history[-1]["features"].shape == (16, 16)
    with pytest.raises(ValueError, match="frame input latents needs --tokenizer|frame input"):
        TrainConfig(data=str(ds_copy), out=str(tmp_path / "x"), frame_input="pixels")


@pytest.fixture
def encoder_runs(tok):
    """The batch sizes the tokenizer's encoder runs on while the test lasts."""
    runs = []
    hook = tok.model.encoder.register_forward_pre_hook(lambda module, args: runs.append(len(args[0])))
    yield runs
    hook.remove()


def test_tokens_and_latents_views_come_from_one_encoder_pass_and_match_separate_ones(ds_copy, tok, tmp_path,
                                                                                     encoder_runs):
    import shutil

    from entl.data import Dataset
    from entl.tokenizer.view import write_views

    separate = tmp_path / "separate"
    shutil.copytree(ds_copy, separate)
    for kind in ("tokens", "latents"):
        write_view(separate, tok, kind=kind)
    frames = Dataset(ds_copy).frames
    encoder_runs.clear()
    paths = write_views(ds_copy, tok, ("tokens", "latents"), batch_size=16)
    assert [p.name.split("-")[0] for p in paths] == ["tokens", "latents"]
    assert sum(encoder_runs) == frames  # every frame through the encoder once, not twice
    for kind in ("tokens", "latents"):
        np.testing.assert_array_equal(load_view(ds_copy, tok.hash, kind), load_view(separate, tok.hash, kind))
    encoder_runs.clear()
    assert write_views(ds_copy, tok, ("tokens", "latents")) == paths and encoder_runs == []  # both up to date
    shutil.rmtree(paths[1])
    write_views(ds_copy, tok, ("tokens", "latents"), batch_size=16)  # only the missing latents
    assert sum(encoder_runs) == frames
    np.testing.assert_array_equal(load_view(ds_copy, tok.hash, "latents"), load_view(separate, tok.hash, "latents"))


def test_a_predicted_frame_enters_a_latents_model_as_the_latents_of_its_decoded_image(tok, dataset, tmp_path,
                                                                                      monkeypatch):
    """Not as its codebook vectors, which lie outside the space the model was trained in; and an
    evaluated agent decodes in fp32 even where ``auto`` would pick bf16."""
    from entl.agent import Agent
    from entl.data import Dataset
    from entl.model import ENTL, ENTLConfig
    from entl.train.checkpoint import save_checkpoint

    cfg = ENTLConfig.preset("entl-tiny", d_model=32, n_heads=2, n_spatial=1, n_temporal=1, n_head_layers=1,
                            vocab_size=tok.vocab_size, image_tokens=16, frame_features=tok.latent_dim)
    tok_path = tmp_path / "tok.pt"
    tok.save(tok_path)
    save_checkpoint({"model": ENTL(cfg).state_dict(), "optimizer": {}, "scheduler": {}, "step": 0,
                     "config": cfg.to_dict(), "train_config": {"tokenizer": str(tok_path)}, "rng": {},
                     "data_position": 0}, tmp_path / "run" / "last.pt")
    monkeypatch.setattr("entl.precision.cpu_has_native_bf16", lambda: True)
    from entl.tokenizer import Tokenizer

    assert Tokenizer.load(tok_path).precision == "bf16"  # what auto gives on such a CPU
    agent = Agent.from_checkpoint(tmp_path / "run")
    assert agent.tokenizer.precision == "fp32"
    monkeypatch.undo()
    tokens = tok.encode(Dataset(dataset).rgb(0, 1))
    got = agent.policy.token_features(torch.as_tensor(tokens).view(-1))
    want = tok.latents(tok.decode(tokens))[0].reshape(16, -1)
    assert torch.allclose(got, want) and not torch.allclose(got, tok.code_latents(tokens)[0].reshape(16, -1))


def test_an_agent_refuses_a_tokenizer_other_than_its_runs(tok, tmp_path):
    """Another tokenizer of the same grid and codebook size loaded and ran, on codes that mean other things."""
    from entl.agent import Agent
    from entl.model import ENTL, ENTLConfig
    from entl.train.checkpoint import save_checkpoint

    cfg = ENTLConfig.preset("entl-tiny", d_model=32, n_heads=2, n_spatial=1, n_temporal=1, n_head_layers=1,
                            vocab_size=tok.vocab_size, image_tokens=16)
    tok_path = tmp_path / "tok.pt"
    tok.save(tok_path)
    state = {"model": ENTL(cfg).state_dict(), "optimizer": {}, "scheduler": {}, "step": 0, "config": cfg.to_dict(),
             "train_config": {"tokenizer": str(tok_path)}, "rng": {}, "data_position": 0}
    save_checkpoint({**state, "tokenizer_hash": tok.hash}, tmp_path / "run" / "last.pt")
    assert Agent.from_checkpoint(tmp_path / "run").source["tokenizer_hash"] == tok.hash
    save_checkpoint({**state, "tokenizer_hash": "0" * 64}, tmp_path / "run" / "last.pt")
    with pytest.raises(EntlError, match=r"is not the one .* was trained with \(hash 000000000000\)"):
        Agent.from_checkpoint(tmp_path / "run")
