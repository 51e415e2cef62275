"""Object probe: can the object category in view be read from what the model is given of a frame?

An ObjectNav agent must stop at the goal's category and pass the others. If a frame's tokens do
not say which object is in view, no policy trained on them can. The probe trains a small
classifier, on the train tours' frames, to tell "category c alone in view" (a valid ObjectNav
goal state, ``visible``) from "nothing in view", and scores it on another dataset's frames
(the val tours: other houses). It reads one of three inputs:

* ``tokens``: the frame's VQ tokens (a learned embedding per code and slot, then an MLP);
* ``latents``: the tokenizer's encoder output before quantization (an MLP);
* ``pixels``: the RGB frame itself (a small CNN): what a frame holds at all.

The classifier is trained for a fixed number of epochs and scored once at the end: nothing is
chosen on the scored frames. "Nothing in view" frames are drawn (seeded) to match the object
frames in number, so object-vs-none chance is 0.5; the categories are not balanced against each
other, so category chance is the share of the most common category among the scored object
frames (what always naming it would score), not 1 / categories.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from entl.data import Dataset
from entl.errors import EntlError
from entl.tokenizer.frames import read_frames

INPUTS = ("tokens", "latents", "pixels")


def probe_frames(visible: np.ndarray, max_frames: int | None, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices and labels: every frame with exactly one category in view (label = that
    category), as many with none in view (label = number of categories), at most ``max_frames``
    in all (half of each), in frame order."""
    visible = np.asarray(visible, bool)
    C = visible.shape[1]
    one, none = np.flatnonzero(visible.sum(1) == 1), np.flatnonzero(~visible.any(1))
    if not len(one):
        raise EntlError("no frame has an object alone in view; collect tours (`entl collect`) with objects")
    rng = np.random.default_rng(seed)
    k = min(len(one), len(none), max_frames // 2 if max_frames else len(one))
    idx = np.sort(np.r_[rng.choice(one, k, replace=False), rng.choice(none, k, replace=False)])
    labels = np.where(visible[idx].any(1), visible[idx].argmax(1), C)
    return idx, labels


def classifier(kind: str, x: torch.Tensor, classes: int, vocab: int | None = None) -> nn.Module:
    """A small classifier for inputs like ``x``: (N, S) tokens, (N, S·F) latents, (N, 3, H, W) uint8 pixels."""
    if kind == "tokens":
        S = x.shape[1]

        class TokenMLP(nn.Module):
            def __init__(self):
                super().__init__()
                self.embed, self.pos = nn.Embedding(vocab, 32), nn.Parameter(torch.zeros(S, 32))
                self.mlp = nn.Sequential(nn.Flatten(), nn.Linear(S * 32, 256), nn.ReLU(), nn.Dropout(0.3),
                                         nn.Linear(256, classes))

            def forward(self, t):
                return self.mlp(self.embed(t) + self.pos)

        return TokenMLP()
    if kind == "latents":
        return nn.Sequential(nn.Linear(x.shape[1], 256), nn.ReLU(), nn.Dropout(0.3), nn.Linear(256, classes))
    c = 32
    return nn.Sequential(nn.Conv2d(3, c, 3, 2, 1), nn.ReLU(), nn.Conv2d(c, 2 * c, 3, 2, 1), nn.ReLU(),
                         nn.Conv2d(2 * c, 2 * c, 3, 2, 1), nn.ReLU(), nn.Conv2d(2 * c, 2 * c, 3, 2, 1), nn.ReLU(),
                         nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(2 * c * 16, 256), nn.ReLU(),
                         nn.Dropout(0.3), nn.Linear(256, classes))


def _scaled(x: torch.Tensor) -> torch.Tensor:
    return x.float() / 255 - 0.5 if x.dtype == torch.uint8 else x


def fit_and_score(kind: str, x_train: torch.Tensor, y_train: np.ndarray, x_val: torch.Tensor, y_val: np.ndarray,
                  categories: int, *, vocab: int | None = None, epochs: int = 10, seed: int = 0,
                  progress: bool = False) -> dict:
    """Train the probe on (x_train, y_train) and score it on (x_val, y_val); labels 0..C-1 are
    categories, C is "none in view"."""
    torch.manual_seed(seed)
    y_train, y_val = torch.as_tensor(y_train, dtype=torch.long), torch.as_tensor(y_val, dtype=torch.long)
    net = classifier(kind, x_train, categories + 1, vocab)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=0.05)
    g = torch.Generator().manual_seed(seed)
    for _ in tqdm(range(epochs), desc=f"probe {kind}", unit="epoch", disable=not progress):
        net.train()
        perm = torch.randperm(len(y_train), generator=g)
        for a in range(0, len(perm), 128):
            b = perm[a:a + 128]
            x = _scaled(x_train[b])
            if kind == "pixels" and torch.rand((), generator=g) < 0.5:
                x = x.flip(-1)  # a mirrored view shows the same objects
            loss = nn.functional.cross_entropy(net(x), y_train[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()
    with torch.no_grad():
        pred = torch.cat([net(_scaled(x_val[a:a + 512])).argmax(1) for a in range(0, len(x_val), 512)])
    obj = y_val < categories
    return {"input": kind, "train_frames": len(y_train), "val_frames": len(y_val),
            "val_object_frames": int(obj.sum()),
            "object_vs_none_accuracy": float(((pred < categories) == obj).float().mean()),
            "category_accuracy": float((pred[obj] == y_val[obj]).float().mean()) if obj.any() else float("nan"),
            # always naming the most common category: the categories are as the tours met them, not balanced
            "category_chance": float(torch.bincount(y_val[obj], minlength=categories).max() / obj.sum())
            if obj.any() else float("nan")}


def probe_inputs(tok, ds: Dataset, idx: np.ndarray, kind: str) -> torch.Tensor:
    frames = read_frames(ds, idx)
    if kind == "pixels":
        return torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous()  # uint8: scaled a batch at a time
    if kind == "tokens":
        return torch.as_tensor(tok.encode(frames)).reshape(len(idx), -1).long()
    return torch.as_tensor(tok.latents(frames)).reshape(len(idx), -1).float()


def object_probe(tok, train_dir, val_dir, *, inputs=INPUTS, epochs: int = 10, max_frames: int | None = 20000,
                 seed: int = 0, progress: bool = False) -> dict:
    """For each input of ``inputs``: how well the category alone in view is read from it, trained on
    ``train_dir``'s frames and scored on ``val_dir``'s."""
    for kind in inputs:
        if kind not in INPUTS:
            raise EntlError(f"unknown probe input {kind!r}; valid: {', '.join(INPUTS)}")
    if Path(train_dir).resolve() == Path(val_dir).resolve():
        raise EntlError(f"--val-data is --data ({train_dir}): the probe would be scored on the frames it was trained "
                        "on; give a collection of other houses (e.g. `entl collect --split val`)")
    train, val = Dataset(train_dir), Dataset(val_dir)
    if train.categories != val.categories:
        raise EntlError(f"{train_dir} and {val_dir} have other object categories; collect both with this entl")
    C = len(train.categories)
    itr, ytr = probe_frames(train.array("visible"), max_frames, seed)
    iva, yva = probe_frames(val.array("visible"), None, seed)
    out = {"task": "object-probe", "tokenizer_grid": list(tok.grid), "categories": train.categories, "results": []}
    for kind in inputs:
        xtr, xva = probe_inputs(tok, train, itr, kind), probe_inputs(tok, val, iva, kind)
        if kind == "latents":  # standardise each feature on the training frames
            mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
            xtr, xva = (xtr - mu) / sd, (xva - mu) / sd
        out["results"].append(fit_and_score(kind, xtr, ytr, xva, yva, C, vocab=tok.vocab_size, epochs=epochs,
                                            seed=seed, progress=progress))
    return out


def format_probe(result: dict) -> str:
    r0 = result["results"][0]
    lines = [f"object probe: {r0['train_frames']} train frames, {r0['val_frames']} scored "
             f"({r0['val_object_frames']} with an object); chance 0.50 object-vs-none, "
             f"{r0['category_chance']:.2f} category",
             f"{'input':8s} {'object vs none':>15s} {'category':>9s}"]
    for r in result["results"]:
        lines.append(f"{r['input']:8s} {r['object_vs_none_accuracy']:15.3f} {r['category_accuracy']:9.3f}")
    return "\n".join(lines)
