"""PPO in the simulator (DESIGN §8, the DD-PPO role): ``entl baseline train --kind ppo``.

Stable-Baselines3 PPO with a ``MultiInputPolicy`` (NatureCNN on the 64×64 image — its three
convolutions leave a 4×4 map — beside the goal vector) trains on the train houses through
``ppo_env``'s shaped reward and observation, in ``--envs`` forkserver workers. Defaults follow
DD-PPO (Wijmans et al. 2020): 128-step rollouts per worker, 4 epochs of 2 minibatches,
lr 2.5e-4, clip 0.2, γ 0.99, GAE λ 0.95, entropy 0.01, gradient norm 0.2. A worker runs 8
episodes in one house (``--house-episodes``), each from a new start to a new goal, before it
builds the next: an untrained policy stops within a few steps, and building a house (~65 ms)
would otherwise take most of the collection time. A run still meets thousands of houses.
The default policy (``--policy cnn``) is feed-forward, so it has no memory of where it has been
— and, as the envs give no pose sensor, no way to track a PointNav goal once it has moved away
from the start. ``--policy lstm`` is DD-PPO's recurrent form: sb3-contrib's ``RecurrentPPO``
with the same features through an LSTM (256 units, actor and critic each), its state carried
from step to step and cleared at each episode's start, in training and in evaluation alike; on a
2-core CPU it trains at about half the cnn policy's frames/s (its update takes 5× as long).

A run directory holds ``config.json`` (``"kind": "ppo"``, task, obs, frames, seed, the
resolved settings and SB3 hyperparameters), ``metrics.jsonl`` (one line per rollout once it is
trained on: frames, episodes finished, their mean return, length and success, frames/s,
seconds collecting and updating, and the update's losses) and ``last.zip`` (the SB3 model with
its optimizer), rewritten atomically every ``save_every`` frames and at the end. ``--resume``
continues ``last.zip`` up to ``--frames`` with fresh env streams (the workers' episodes in
flight are not saved, so it is not bit-identical to an uninterrupted run). Training stops at
the first rollout boundary at or past ``--frames`` (rollouts are ``n_steps × envs`` frames).

:func:`load_ppo` gives the evaluation harness a :class:`PPOAgent` (``entl eval --agent RUN``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from entl.baselines.ppo_env import OBS_KINDS, SUCCESS_BONUS, TIME_PENALTY, make_vec_env, policy_observation
from entl.errors import EntlError, check_choice
from entl.fileio import atomic_write_json, jsonl_line, truncate_jsonl
from entl.machine import describe
from entl.rundir import agent_source, check_run_out

KIND = "ppo"
TASKS = ("pointnav", "objectnav")
# --policy: SB3's policy class name per choice (lstm: sb3-contrib's RecurrentPPO)
POLICIES = {"cnn": "MultiInputPolicy", "lstm": "MultiInputLstmPolicy"}
# what a resumed run may change; everything else comes from its config.json
RESUME_OVERRIDES = ("frames", "out", "quiet", "device", "save_every")


@dataclass
class PPOTrainConfig:
    out: str
    """run directory: config.json, metrics.jsonl, last.zip"""
    task: str = "pointnav"
    obs: str = "rgb"
    """``rgb`` or ``rgbd`` (a depth channel, as DD-PPO's depth agents)"""
    policy: str = "cnn"
    """``cnn`` (feed-forward) or ``lstm`` (recurrent, as DD-PPO's)"""
    frames: int = 2_000_000
    """total env steps over all workers (a resumed run continues up to this)"""
    envs: int = 2
    seed: int = 0
    """policy initialisation and env-stream seed"""
    resolution: int = 64
    noise: str = "none"
    house_episodes: int = 8
    """episodes a worker runs in one house (new start and goal each) before it draws the next:
    building a house costs ~65 ms, and an untrained policy's episodes last a few steps"""
    randomize_appearance: bool = False
    """the train houses with their textures and light randomized, as the tours of ``entl collect
    --randomize-appearance`` that the ENTL rows of a study train on"""
    success_bonus: float = SUCCESS_BONUS
    time_penalty: float = TIME_PENALTY
    n_steps: int = 128
    """rollout length per worker"""
    minibatches: int = 2
    epochs: int = 4
    lr: float = 2.5e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.2
    save_every: int = 50_000
    """frames between writes of last.zip"""
    device: str = "auto"
    quiet: bool = False

    def __post_init__(self):
        check_choice("task", self.task, TASKS)
        check_choice("--obs", self.obs, OBS_KINDS)
        check_choice("--policy", self.policy, tuple(POLICIES))
        # entl.envs.world.NOISE_PROFILES, not imported: it loads MiniWorld, which only the workers need
        check_choice("noise profile", self.noise, ("none", "stochastic"))
        for name in ("frames", "envs", "n_steps", "minibatches", "epochs", "save_every", "house_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be ≥ 1, got {getattr(self, name)}")
        if (self.n_steps * self.envs) % self.minibatches:
            raise ValueError(f"a rollout of --n-steps {self.n_steps} × --envs {self.envs} frames does not split "
                             f"into {self.minibatches} equal minibatches; change --n-steps or --minibatches")

    def sb3_kwargs(self) -> dict:
        """Keyword arguments of ``stable_baselines3.PPO`` (recorded in config.json)."""
        return {"n_steps": self.n_steps, "batch_size": self.n_steps * self.envs // self.minibatches,
                "n_epochs": self.epochs, "learning_rate": self.lr, "gamma": self.gamma,
                "gae_lambda": self.gae_lambda, "clip_range": self.clip_range, "ent_coef": self.ent_coef,
                "vf_coef": self.vf_coef, "max_grad_norm": self.max_grad_norm}

    def env_kwargs(self) -> dict:
        return {"resolution": self.resolution, "noise": self.noise, "success_bonus": self.success_bonus,
                "time_penalty": self.time_penalty, "house_episodes": self.house_episodes,
                "randomize_appearance": self.randomize_appearance}


def algorithm(policy: str):
    """The SB3 algorithm class that trains and loads a ``--policy`` (imported when used)."""
    if policy == "lstm":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    from stable_baselines3 import PPO

    return PPO


def _atomic_save_model(model, path: Path) -> None:
    # SB3 writes a zip; into an open file so it cannot append its own ".zip" to the temp name
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        model.save(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def saved_frames(path: Path) -> int | None:
    """The env steps a saved SB3 model (``last.zip``) has trained for, None where there is no
    readable one: read from the zip's ``data`` entry, without loading the policy."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return int(json.loads(z.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _callbacks(cfg: PPOTrainConfig, out: Path):
    """Metrics, checkpoints and the progress bar as one SB3 callback (imports SB3 lazily)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class RunCallback(BaseCallback):
        """Per rollout, once it is trained on (the next rollout's start, or the end of training):
        one metrics.jsonl line and, every ``save_every`` frames, last.zip. SB3's own progress bar
        needs ``rich``; this one is plain tqdm."""

        def _on_training_start(self) -> None:
            self.log = open(out / "metrics.jsonl", "a")
            self.bar = tqdm(total=cfg.frames, initial=self.num_timesteps, disable=cfg.quiet, unit="frame",
                            desc=f"train ppo {cfg.task}/{cfg.obs}", dynamic_ncols=True, unit_scale=True)
            self.episodes: list[dict] = []
            self.pending: dict | None = None
            self.rollouts, self.saved_at = 0, self.num_timesteps
            self.t0, self.frames0 = time.perf_counter(), self.num_timesteps
            self.last: dict = {}

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:  # Monitor's summary on an episode's last step
                    ep = info["episode"]
                    self.episodes.append({"r": float(ep["r"]), "l": int(ep["l"]), "s": bool(ep["success"])})
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_rollout_end(self) -> None:
            eps, self.episodes = self.episodes, []
            self.rollouts += 1
            self.t_collected = time.perf_counter()
            self.pending = {"frames": int(self.num_timesteps), "rollout": self.rollouts, "episodes": len(eps),
                            "ep_reward_mean": float(np.mean([e["r"] for e in eps])) if eps else None,
                            "ep_length_mean": float(np.mean([e["l"] for e in eps])) if eps else None,
                            "success_rate": float(np.mean([e["s"] for e in eps])) if eps else None}

        def _on_rollout_start(self) -> None:
            self._flush()

        def _on_training_end(self) -> None:
            self._flush()
            self.bar.close()
            self.log.close()

        def _flush(self) -> None:
            if self.pending is None:
                return
            m, self.pending = self.pending, None
            now = time.perf_counter()
            m["frames_per_s"] = (self.num_timesteps - self.frames0) / max(now - self.t0, 1e-9)
            # where the time goes: stepping the workers vs the PPO update on this process
            m["collect_s"], m["update_s"] = self.t_collected - self.t0, now - self.t_collected
            self.t0, self.frames0 = now, self.num_timesteps
            m.update({k.split("/", 1)[1]: float(v) for k, v in self.model.logger.name_to_value.items()
                      if k.startswith("train/")})
            self.log.write(jsonl_line(m))
            self.log.flush()
            self.last = m
            if m["success_rate"] is not None:
                self.bar.set_postfix(success=f"{m['success_rate']:.2f}", reward=f"{m['ep_reward_mean']:.2f}")
            if self.num_timesteps - self.saved_at >= cfg.save_every:
                _atomic_save_model(self.model, out / "last.zip")
                self.saved_at = self.num_timesteps

    return RunCallback()


def train(cfg: PPOTrainConfig, *, resume: bool = False) -> dict:
    """Train (or with ``resume`` continue ``cfg.out/last.zip``) up to ``cfg.frames``; return the
    last metrics line (empty when there was nothing left to train)."""
    import stable_baselines3
    import torch
    from stable_baselines3.common.utils import set_random_seed

    out = Path(cfg.out)
    check_run_out(out, "ppo")
    last = out / "last.zip"
    if resume:
        if not last.exists():
            raise EntlError(f"--resume: {last} does not exist; start the run without --resume")
        saved = read_config(out)
        if saved.get("kind") != KIND:
            raise EntlError(f"{out} is a {saved.get('kind') or 'ENTL'} run, not ppo; resume it with its own command")
        cfg = dataclasses.replace(PPOTrainConfig(**saved["train"]), **{k: getattr(cfg, k) for k in RESUME_OVERRIDES})
    elif last.exists():
        raise FileExistsError(f"{out} already holds a run ({last}); pass --resume to continue it "
                              "or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    device = cfg.device if cfg.device != "auto" else ("cuda" if torch.cuda.is_available() else "cpu")
    algo = algorithm(cfg.policy)

    model, resumes = None, []
    if resume:
        resumes = saved.get("resumes", [])
        try:
            model = algo.load(last, device=device)
        except Exception as exc:
            raise EntlError(f"{last} is not a readable SB3 model ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0][:160] if str(exc) else ''}); start a new run") from exc
    start = int(model.num_timesteps) if model is not None else 0
    if start >= cfg.frames:
        return {}
    if start:  # a resumed run reseeds its RNG and envs from here: where and how it went on is part of its result
        resumes = [*resumes, {"start_frame": start, "device": device, "machine": describe()["cpu"]}]
    set_random_seed(cfg.seed + start)  # python, numpy, torch: minibatch order and action sampling
    vec = make_vec_env(cfg.task, cfg.obs, cfg.seed, cfg.envs, start_frame=start, **cfg.env_kwargs())
    try:
        if model is None:
            # seed=None: SB3 would reseed the workers as seed + index, over ppo_env.env_seed's streams
            model = algo(POLICIES[cfg.policy], vec, seed=None, verbose=0, device=device, **cfg.sb3_kwargs())
        else:
            model.set_env(vec, force_reset=True)
        resolved = {"kind": KIND, "task": cfg.task, "obs": cfg.obs, "frames": cfg.frames, "seed": cfg.seed,
                    "train": dataclasses.asdict(cfg), "ppo": cfg.sb3_kwargs(), "policy": POLICIES[cfg.policy],
                    "observation": {k: list(s.shape) for k, s in vec.observation_space.spaces.items()},
                    "device": device, "threads": torch.get_num_threads(),
                    "params": sum(p.numel() for p in model.policy.parameters()),
                    "stable_baselines3": stable_baselines3.__version__, "machine": describe(), "resumes": resumes}
        if cfg.policy == "lstm":
            import sb3_contrib

            resolved["sb3_contrib"] = sb3_contrib.__version__
        atomic_write_json(out / "config.json", resolved)
        metrics_path = out / "metrics.jsonl"
        if resume:
            truncate_jsonl(metrics_path, start, key="frames")  # rollouts logged after the checkpoint go
        else:  # a fresh run in a directory left by a run that never reached a checkpoint
            metrics_path.unlink(missing_ok=True)
        callback = _callbacks(cfg, out)
        model.learn(total_timesteps=cfg.frames - start, callback=callback, reset_num_timesteps=not resume)
        _atomic_save_model(model, last)
        return callback.last
    finally:
        vec.close()


def read_config(run: str | Path) -> dict:
    path = Path(run) / "config.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise EntlError(f"{path} is missing; it is written when `entl baseline train --kind ppo` starts") from None
    except ValueError as exc:
        raise EntlError(f"{path} is not valid JSON ({exc}); restore it from the run or retrain") from None


# -- evaluation ----------------------------------------------------------------------------------

class PPOAgent:
    """A PPO run in the harness: ``reset(env, obs, info)``, ``act(obs, info) -> action``, ``name``.

    Builds the training observation from ``obs`` (``rgb``, ``goal``). An ``rgbd`` policy was also
    given depth, a sensor the envs' obs do not carry: it reads ``obs["depth"]`` (metres, H×W)
    when present, else renders it from the env handed to ``reset`` — the camera's own depth
    buffer at the current pose, nothing privileged. Greedy unless a temperature is given. A
    recurrent (``lstm``) policy carries its LSTM state from one ``act`` to the next; ``reset``
    starts it afresh, as an episode's first step did in training.
    """

    def __init__(self, policy, task: str, obs_kind: str, resolution: int, name: str,
                 temperature: float = 0.0, seed: int = 0):
        import torch

        self.policy = policy.eval()
        self.task, self.obs_kind, self.resolution, self.name = task, obs_kind, resolution, name
        self.temperature = float(temperature)
        self.rng = torch.Generator().manual_seed(seed)
        self._world = None
        self.last: dict = {}
        self.recurrent = hasattr(policy, "lstm_actor")  # sb3-contrib's RecurrentActorCriticPolicy
        self._state = None

    def seed_episode(self, seed: int) -> None:
        self.rng.manual_seed(seed)

    def reset(self, env, obs, info=None) -> None:
        shape = np.shape(obs["rgb"])
        if shape[:2] != (self.resolution, self.resolution):
            raise EntlError(f"{self.name} was trained on {self.resolution}×{self.resolution} frames but the env "
                            f"renders {shape[0]}×{shape[1]}; evaluate with --resolution {self.resolution}")
        self._world = None
        self._state = None
        if self.obs_kind == "rgbd" and "depth" not in obs:
            if env is None:
                raise EntlError(f"{self.name} is an rgbd policy: give it the env in reset() (or obs['depth'])")
            self._world = env.unwrapped.world

    def observation(self, obs) -> dict:
        depth = None
        if self.obs_kind == "rgbd":
            # re-render rather than read the framebuffer: the caller may have drawn since the step
            depth = obs["depth"] if "depth" in obs else self._world.render_depth()
        return policy_observation(obs, self.task, depth)

    def act(self, obs, info=None) -> int:
        import torch

        x, _ = self.policy.obs_to_tensor(self.observation(obs))
        with torch.no_grad():
            if self.recurrent:
                start = self._state is None
                if start:  # zeros, as SB3-contrib's predict() starts a state
                    zeros = torch.zeros(self.policy.lstm_hidden_state_shape, device=self.policy.device)
                    self._state = (zeros, zeros.clone())
                starts = torch.tensor([float(start)], device=self.policy.device)
                dist, self._state = self.policy.get_distribution(x, self._state, starts)
            else:
                dist = self.policy.get_distribution(x)
            logits = dist.distribution.logits[0].float().cpu()
        self.last["action_logits"] = logits
        if self.temperature <= 0:
            return int(logits.argmax())
        return int(torch.multinomial(torch.softmax(logits / self.temperature, -1), 1, generator=self.rng))


def load_ppo(run: str | Path, task: str, *, seed: int = 0, pose_sensor: str = "none", temperature: float = 0.0,
             tokenizer: str | None = None) -> PPOAgent:
    """The agent of a PPO run (its directory, or its ``last.zip``) for ``task``."""
    check_choice("task", task, TASKS)
    if pose_sensor != "none":
        raise ValueError(f"--pose-sensor {pose_sensor} is for ENTL runs; the PPO baseline has no pose input")
    if tokenizer:
        raise ValueError("--tokenizer is for ENTL and the token baselines; a PPO run reads raw frames")
    run = Path(run)
    run_dir, path = (run, run / "last.zip") if run.is_dir() else (run.parent, run)
    config = read_config(run_dir)
    if config.get("task") != task:
        raise EntlError(f"{run_dir} is a PPO policy for {config.get('task')}, not {task}; evaluate it with "
                        f"--task {config.get('task')} or train one with --task {task}")
    if not path.exists():
        raise EntlError(f"no trained baseline at {run} (expected {path}); train one with "
                        f"`entl baseline train --kind ppo --task {task} --out {run_dir}`")
    try:
        model = algorithm(config.get("train", {}).get("policy", "cnn")).load(path, device="cpu")
    except Exception as exc:
        raise EntlError(f"{path} is not a readable SB3 PPO model ({type(exc).__name__}: "
                        f"{str(exc).splitlines()[0][:160] if str(exc) else ''}); retrain it") from exc
    train_cfg = config.get("train", {})
    agent = PPOAgent(model.policy, task, config.get("obs", "rgb"), int(train_cfg.get("resolution", 64)),
                     name=f"ppo:{run_dir.name}" + (f"+T{temperature:g}" if temperature > 0 else ""),
                     temperature=temperature, seed=seed)
    agent.source = agent_source(path, saved_frames(path), None, temperature=temperature)
    return agent
