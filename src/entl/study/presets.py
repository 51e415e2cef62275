"""Study presets and rows: what ``entl study --preset P`` collects, trains and evaluates.

A *row* is one training recipe (a line of the paper's tables): the preset's ENTL, an ablation
of it, ENTL at another size, or a baseline. A *preset* fixes everything a row does not: the
data (collected once, with the demo's ``--perturb 0.2`` and DESIGN §1's stochastic motion, so
that there is a turn and step error for localization to correct), the tokenizer,
the optimisation (steps, batch, lr: every behaviour-cloning row gets the same), the number of
evaluation episodes and which rows run by default. Kept free of heavy imports so
``entl study --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from entl.errors import check_choice


@dataclass(frozen=True)
class Row:
    name: str
    kind: str
    """``entl``, ``il-lstm``, ``decision-transformer`` or ``ppo``"""
    label: str
    """how the tables name it"""
    args: tuple[str, ...] = ()
    """extra ``entl train`` / ``entl baseline train`` arguments"""
    model: str | None = None
    """ENTL model preset; None = the study preset's"""
    eval_args: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    """per task, extra ``run_eval`` keywords: ((task, ((name, value), ...)), ...)"""

    def eval_kwargs(self, task: str) -> dict:
        return dict(dict(self.eval_args).get(task, ()))


DATA_ROW, DATA_ROW_FRAMES = "entl-data-20k", 20_000
SCALING_ROWS = ("entl-micro", "entl-tiny", "entl-small", "entl-10m", "entl-50m", "entl-100m")
ROWS: dict[str, Row] = {r.name: r for r in (
    Row("entl", "entl", "ENTL (ours)"),
    Row("entl-no-frame-loss", "entl", "ENTL, no frame loss", ("--frame-loss-weight", "0")),
    Row("entl-no-pose-loss", "entl", "ENTL, no pose loss", ("--pose-loss-weight", "0")),
    Row("entl-no-hst", "entl", "ENTL, no hindsight relabelling (HST)", ("--no-hst",)),
    # the paper's CLIP variant: a frame encoder's per-patch features instead of VQ tokens; here the
    # encoder is the tokenizer's own, before quantization (no pretrained weights can be fetched)
    Row("entl-latents", "entl", "ENTL, frame input = tokenizer latents before quantization",
        ("--frame-input", "latents")),
    # turns and steps read from the pixels (entl.model.motion); its localization estimate takes the pose
    # head's heading and the commanded step lengths, the weights chosen on dev episode sets
    Row("entl-motion", "entl", "ENTL + motion encoder (RGB pairs, turn cost volume)",
        ("--set", "motion_encoder=8"),
        eval_args=(("localization", (("head_weight", 0.0), ("heading_weight", 1.0))),)),
    # the tokens and, in their slots, what a CNN reads of the frame's pixels (entl.model.pixels):
    # at 4x4 tokens a classifier reads the category in view 24% of the time, from the pixels 92%;
    # with the object head, which labels what is in view at every frame. Its ObjectNav agent stops
    # only where that head gives the goal's category >= 0.5, the gate chosen on the dev split (seed 0's
    # model, 30 episodes: no gate 0.20, 0.3 -> 0.53, 0.5 -> 0.67, 0.7 -> 0.50)
    Row("entl-pixels", "entl", "ENTL + pixel encoder (RGB CNN into the image-token slots) + object head, "
        "its Stop gated on that head", ("--set", "pixel_encoder=16", "--set", "object_loss_weight=1"),
        eval_args=(("objectnav", (("stop_gate", 0.5),)),)),
    *(Row(m, "entl", f"ENTL `{m}`", (), m) for m in SCALING_ROWS),
    # the paper's yardstick against PPO is frames of experience: the same recipe on the first 20,000
    # frames of the tours (a sixth of the cpu preset's), so that the cpu preset's PPO gets 20x its frames
    Row(DATA_ROW, "entl", f"ENTL on the first whole tours, up to {DATA_ROW_FRAMES:,} frames",
        ("--data-frames", str(DATA_ROW_FRAMES))),
    Row("il-lstm", "il-lstm", "IL RGB + LSTM (behaviour cloning)"),
    Row("decision-transformer", "decision-transformer", "Decision Transformer"),
    Row("ppo", "ppo", "PPO (simulator, reward; PointNav only)"),
    # DD-PPO's depth agents: the same PPO with a depth channel beside the RGB
    Row("ppo-rgbd", "ppo", "PPO RGB-D (simulator, reward, a depth channel; PointNav only)", ("--obs", "rgbd")),
    # DD-PPO's recurrent policy: the same features through an LSTM, so it can remember where it has been
    Row("ppo-lstm", "ppo", "PPO + LSTM (simulator, reward, a recurrent policy; PointNav only)", ("--policy", "lstm")),
)}
ABLATION_ROWS = ("entl-no-frame-loss", "entl-no-pose-loss", "entl-no-hst")

# Beside each ENTL row's own localization estimate (the one its agent navigates with: by default the
# commanded motion, with the pose head telling blocked moves, which on these trajectories reads as dead
# reckoning), the pose head's estimate alone: what the pose loss and the encoders change.
POSE_HEAD_LOCALIZATION = "localization-head"
POSE_HEAD_OPTIONS = (("head_weight", 1.0), ("heading_weight", 1.0))


def eval_task(task: str) -> str:
    """The ``run_eval`` task of a study evaluation (``localization-head`` is a localization)."""
    return "localization" if task == POSE_HEAD_LOCALIZATION else task


def eval_options(row: str, task: str) -> dict:
    """The agent options a row is evaluated with on ``task`` (a study evaluation's name)."""
    return dict(POSE_HEAD_OPTIONS) if task == POSE_HEAD_LOCALIZATION else ROWS[row].eval_kwargs(task)
BASELINE_ROWS = ("il-lstm", "decision-transformer", "ppo", "ppo-rgbd", "ppo-lstm")
ENCODER_ROWS = ("entl-latents", "entl-motion", "entl-pixels")


def has_ppo(rows) -> bool:
    """Whether any of ``rows`` is a PPO row (trained in the simulator on env steps, not on the dataset)."""
    return any(r in ROWS and ROWS[r].kind == "ppo" for r in rows)


@dataclass(frozen=True)
class StudyPreset:
    name: str
    train_frames: int
    """frames of expert tours to collect in the train houses"""
    val_frames: int
    """frames of validation tours (val houses): the training runs' validation loss"""
    workers: int = 2
    # the expert keeps 0.3 m clear of walls: it halved the PointNav timeouts pinned against a wall
    # (docs/experiments.md, "Where PointNav fails")
    collect_args: tuple[str, ...] = ("--noise", "stochastic", "--perturb", "0.2", "--keep-clear", "0.3")
    randomize_appearance: bool = False
    """the train tours (and PPO's train houses) with randomized textures and light (``entl collect
    --randomize-appearance``; ``entl study --randomize-appearance``); the val tours keep val's own.
    Off by default: over three seeds of the demo's recipe it moved successes from `val` to `shift`
    in one seed and cost `val` in another (docs/experiments.md, "What appearance randomization buys")"""
    tokenizer_preset: str = "quick"
    tokenizer_steps: int = 1000
    model: str = "entl-tiny"
    """the ENTL preset of the ``entl`` row and its ablations"""
    steps: int = 800
    batch_size: int = 16
    lr: float = 1e-3
    warmup: int = 100
    episodes: int = 20
    """navigation episodes per (task, split); localization and frames use half (at least 2)"""
    temperature: float = 0.0
    """learned agents sample their navigation actions at this temperature (0 = greedy)"""
    rows: tuple[str, ...] = ()
    """rows run when ``--rows`` is not given"""
    sensitivity: tuple[str, ...] = ("data", "model")
    """extra ``entl`` cells: ``data`` = model seed 0 × data seeds 0..K-1, ``model`` = model seeds
    0..K-1 × data seed 0 (the diagonal cells k × k are the other rows' grid)"""
    ppo_frames: int = 128
    """env steps PPO trains for. The paper's yardstick is the frames of experience each method
    gets: ENTL's are its training set (``train_frames``), PPO's its env steps"""
    ppo_args: tuple[str, ...] = ()
    row_args: dict = field(default_factory=dict)
    """per-row extra arguments appended after the preset's (argparse: the last value wins)"""
    device: str = "auto"
    threads: int | None = 1
    """torch CPU threads for training and evaluation (1 on a shared machine)"""

    @property
    def aux_episodes(self) -> int:
        return max(2, self.episodes // 2)


PRESETS: dict[str, StudyPreset] = {p.name: p for p in (
    # tests and a first look: minutes on 2 cores, figures meaningless
    StudyPreset("smoke", train_frames=600, val_frames=300, workers=1, tokenizer_steps=20, steps=4, batch_size=2,
                warmup=2, episodes=2, rows=("entl", "il-lstm"), ppo_frames=128,
                ppo_args=("--envs", "1", "--n-steps", "64", "--minibatches", "1", "--epochs", "1")),
    # the demo's recipe on every row: a day or more on a 2-core CPU machine with 3 seeds and --jobs 2
    # (43 cells). Scaling is micro / tiny / small: entl-10m (7.7x tiny's FLOPs per frame, twice its
    # window) would take about 11 h per seed here. PPO gets only 3.4x ENTL's training frames, as many as
    # the windows ENTL trains on (about 75 min per seed at ~90 frames/s), and 20x those of entl-data-20k;
    # the gpu preset gives it 20x the full training set, RGB, RGB-D and with an LSTM. The rows run in this order: the cheap
    # baselines early, so that the tables' comparisons fill in first.
    StudyPreset("cpu", train_frames=120000, val_frames=3000, workers=2, tokenizer_steps=1000, steps=1600,
                batch_size=16, lr=1e-3, episodes=20, temperature=0.5,  # the demo's (`entl demo --help`)
                rows=("entl", "il-lstm", "decision-transformer", *ABLATION_ROWS, *ENCODER_ROWS, "entl-micro",
                      "entl-small", DATA_ROW, "ppo"),
                ppo_frames=409_600),
    StudyPreset("gpu", train_frames=200000, val_frames=20000, workers=8, tokenizer_steps=4000, model="entl-10m",
                steps=20000, batch_size=64, lr=3e-4, warmup=500, episodes=100,
                rows=("entl", *ABLATION_ROWS, *ENCODER_ROWS, "entl-tiny", "entl-50m", "il-lstm", "decision-transformer",
                      "ppo", "ppo-rgbd", "ppo-lstm"),
                ppo_frames=4_000_000, ppo_args=("--envs", "8"),  # the design's bar: 20x ENTL's 200k frames
                row_args={"entl-tiny": ("--lr", "1e-3"), "entl-50m": ("--lr", "1e-4")}, threads=None),
)}


def get_preset(name: str) -> StudyPreset:
    check_choice("study preset", name, PRESETS)
    return PRESETS[name]


def preset_from_dict(d: dict) -> StudyPreset:
    """The preset a study recorded (``study_config.json``), rebuilt; keys of other versions are ignored."""
    names = {f.name for f in dataclasses.fields(StudyPreset)}
    d = {"randomize_appearance": False, **d}  # a study recorded before the setting collected without it
    return StudyPreset(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})


def parse_rows(text: str | None, preset: StudyPreset) -> tuple[str, ...]:
    """``--rows a,b`` (or the preset's rows), checked against :data:`ROWS`."""
    if not text:
        return preset.rows
    rows = tuple(dict.fromkeys(r.strip() for r in text.split(",") if r.strip()))
    for r in rows:
        check_choice("study row", r, ROWS)
    if not rows:
        raise ValueError(f"--rows names no row; valid: {', '.join(ROWS)}")
    return rows


def row_model(row: Row, preset: StudyPreset) -> str:
    return row.model or preset.model
