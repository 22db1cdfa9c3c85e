"""TrainConfig, the learner's settings (each field declared once: its default, help, bounds
and flag), the presets that fill it, and the update schedule of each kind of device."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp

from mjx_grasp.learn import lagrange
from mjx_grasp.fields import check as check_fields, field
from mjx_grasp.learn import networks as nets_lib


ALGORITHMS = ("dwl_ppo", "ppo_lag", "ppo")
LR_SCHEDULES = ("constant", "linear", "kl")
LOG_STD_CAP_BY = ("schedule", "success")
# log_std_cap_by "success": the cap reaches log_std_final when the training episodes' success
# rate (averaged like J_c) reaches this.
CAP_FULL_SUCCESS = 0.9
COST_ADVANTAGES = ("center", "standardize")
# What an iteration also reports, prefixed "mean_policy_", from the mean-action scenes' episodes.
MEAN_POLICY_METRICS = ("episodes", "episode_cost", "success_rate", "constraint_violation_rate")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    algorithm: str = field("dwl_ppo", "dwl_ppo, or its special cases ppo_lag and ppo",
                           choices=ALGORITHMS)
    num_envs: int = field(2048, "parallel scenes", low=1)
    num_steps: int = field(32, "rollout length per env per iteration (the default preset: 16 from "
                               "2,048 scenes on; below, long enough for 32,768 samples an update)",
                           low=1)
    total_env_steps: int = field(20_000_000, "env steps to train for (the default preset: 4.5 M; "
                                             "beyond 2,048 scenes x 16 steps scaled with the batch "
                                             "to keep 138 updates). With --resume: train the run "
                                             "on to this budget, its schedules kept on the "
                                             "original one", low=1, flag="--total-steps")
    # The budget every schedule (d_max's anneal, m(t), learning-rate decay, the log-std cap)
    # runs over; None: total_env_steps. A run continued for longer (train.py --resume
    # --total-steps N) keeps its original one, and past it each schedule stays at its end.
    schedule_env_steps: int | None = None
    update_epochs: int = field(4, "epochs over each batch", low=1)
    minibatch_size: int = field(0, "samples per SGD step (fixed, SGD steps per env step do not "
                                   "depend on num_envs); 0: batch / --num-minibatches", low=0)
    num_minibatches: int = field(8, "minibatches per epoch, used only when --minibatch-size is 0",
                                 low=0)
    learning_rate: float = field(3e-4, "Adam step size", low=0.0, low_open=True)
    lr_schedule: str = field("constant", "constant; linear: decays to 0; kl: scaled after every "
                                         "SGD step to keep the KL near --desired-kl (x1.5 or "
                                         "/1.5, as rsl_rl's adaptive schedule)",
                             choices=LR_SCHEDULES)
    desired_kl: float = field(0.01, "target KL of --lr-schedule kl", low=0.0, low_open=True)
    gamma: float = field(0.99, "discount", low=0.0, high=1.0, low_open=True)
    gae_lambda: float = field(0.95, "GAE lambda", low=0.0, high=1.0, low_open=True)
    clip: float = field(0.2, "PPO ratio clip", low=0.0, low_open=True)
    entropy_coef: float = field(0.0, "entropy bonus", low=0.0)
    log_std_final: float | None = field(
        None, "cap on the actor's log-std parameters, moving linearly from networks.INIT_LOG_STD to "
              "this on d_max's schedule (once the success gate opens): exploration noise, and with "
              "it the training policy's collisions, shrinks as it converges",
        low=nets_lib.LOG_STD_MIN, high=nets_lib.INIT_LOG_STD)
    log_std_cap_by: str = field("schedule", "what moves the --log-std-final cap: d_max's schedule, "
                                            "or the training success rate (from the success gate "
                                            "to CAP_FULL_SUCCESS)", choices=LOG_STD_CAP_BY)
    state_std: bool = field(False, "the actor's log-std as a second head of its network (a "
                                   "function of the observation, as brax's PPO) instead of one "
                                   "parameter per action")
    value_coef: float = field(0.5, "value-loss weight", low=0.0, low_open=True)
    max_grad_norm: float = field(0.5, "gradient clipping norm", low=0.0, low_open=True)
    hidden: tuple[int, ...] = field((64, 64), "hidden layer widths, e.g. 64,64", low=1)
    normalize_obs: bool = field(True, "running mean/std normalisation of the observations")
    value_scale: float = field(100.0, "the critics learn returns divided by this", low=0.0,
                               low_open=True)
    cost_advantage: str = field("center", "center, or standardize as the reward advantage",
                                choices=COST_ADVANTAGES)
    cost_limit: float = field(25.0, "d_max, cost per episode", low=0.0)
    cost_limit_final: float | None = field(
        None, "d_max moves linearly from --cost-limit to this over --cost-limit-anneal of "
              "training, then stays: loose while the target is being found, tight once it has "
              "been", low=0.0)
    cost_limit_anneal: float = field(0.5, "fraction of the budget the d_max anneal takes",
                                     low=0.0, high=1.0, low_open=True)
    cost_limit_gate: float = field(0.0, "training success rate (averaged like J_c) at which the "
                                        "d_max anneal starts (0: at once)", low=0.0, high=1.0)
    lambda_waits_for_gate: bool = field(False, "hold the multiplier at --lambda-init until the "
                                               "success gate opens: the collisions of a policy "
                                               "that has not found the target yet do not push it "
                                               "away from the target")
    gate_deadline: float | None = field(None, "fraction of the budget at which the success gate "
                                              "opens if success has not opened it", low=0.0,
                                        high=1.0)
    lambda_init: float = field(0.001, "the multiplier's initial value", low=0.0)
    lambda_lr: float = field(0.035, "the multiplier's step size", low=0.0, low_open=True)
    lambda_method: str = field("adam", "the multiplier's update", choices=lagrange.METHODS)
    pid_gains: tuple[float, float, float] = field((0.1, 0.01, 0.01),
                                                  "Kp,Ki,Kd of --lambda-method pid", low=0.0)
    lambda_update_every: int = field(20_000, "env steps per multiplier step (the paper: one per "
                                             "20,000-step update; an iteration takes as many as "
                                             "multiples of it it crosses)", low=1)
    cost_window: int = field(0, "env steps over which J_c averages finished episodes, weighted by "
                                "exp(-age / window) (0: the batch's)", low=0)
    stagger_episodes: bool = field(False, "the first episodes end at spread-out times, so episode "
                                          "ends do not come in waves")
    mean_policy_fraction: float = field(
        0.0, "fraction of the scenes that act with the policy's mean action (the deployed "
             "policy): J_c and the success gate read their episodes only, and no update trains "
             "on their samples (0: J_c reads the training episodes, as the paper)",
        low=0.0, high=1.0, high_open=True)
    m0: float = field(0.2, "Eq. 14's m(0): more weight on the constraint early", low=0.0, high=1.0)
    mf: float = field(0.8, "Eq. 14's m(T)", low=0.0, high=1.0)
    normalize_by_weights: bool = field(True, "divide the DWL-PPO loss by m + lambda (1 - m)")
    seed: int = field(0, "the run's seed", low=0)

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def mean_policy_envs(self) -> int:
        """Scenes acting with the mean action (the last ones), at least one where the fraction
        is positive."""
        if self.mean_policy_fraction <= 0:
            return 0
        return max(1, round(self.num_envs * self.mean_policy_fraction))

    @property
    def train_envs(self) -> int:
        return self.num_envs - self.mean_policy_envs

    @property
    def train_batch_size(self) -> int:
        """Samples an update trains on: the sampling scenes' steps."""
        return self.train_envs * self.num_steps

    @property
    def minibatches(self) -> int:
        """SGD steps per epoch."""
        if self.minibatch_size:
            return max(1, self.train_batch_size // self.minibatch_size)
        return self.num_minibatches

    @property
    def sgd_batch(self) -> int:
        """Samples per SGD step (the whole batch when it is smaller than minibatch_size)."""
        if self.minibatch_size:
            return min(self.minibatch_size, self.train_batch_size)
        return self.train_batch_size // self.num_minibatches

    @property
    def sgd_steps_per_env_step(self) -> float:
        return self.update_epochs * self.minibatches / self.batch_size

    @property
    def num_iterations(self) -> int:
        return max(1, math.ceil(self.total_env_steps / self.batch_size))

    @property
    def schedule_iterations(self) -> int:
        steps = self.total_env_steps if self.schedule_env_steps is None else self.schedule_env_steps
        return max(1, math.ceil(steps / self.batch_size))

    @property
    def lambda_steps_per_iteration(self) -> float:
        """Multiplier steps per iteration on average (exact per env step, see lambda_steps)."""
        return self.batch_size / self.lambda_update_every

    def validate(self) -> None:
        check_fields(self)
        if self.state_std and self.log_std_final is not None:
            raise ValueError("log_std_final caps the log-std parameter, which a state_std actor "
                             "does not have; drop one of them")
        if len(self.pid_gains) != 3 or min(self.pid_gains) < 0:
            raise ValueError(f"pid_gains must be three non-negative numbers (Kp, Ki, Kd), got "
                             f"{self.pid_gains!r}")
        if self.schedule_env_steps is not None and (not isinstance(self.schedule_env_steps, int)
                                                    or self.schedule_env_steps <= 0):
            raise ValueError(f"schedule_env_steps must be a positive integer or None, got "
                             f"{self.schedule_env_steps!r}")
        for name in ("num_envs", "num_steps", "total_env_steps", "update_epochs",
                     "lambda_update_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("minibatch_size", "num_minibatches", "cost_window"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if not self.minibatch_size:
            if not self.num_minibatches:
                raise ValueError("set minibatch_size or num_minibatches (both are 0)")
            if self.train_batch_size % self.num_minibatches:
                raise ValueError(f"the {self.train_batch_size} samples an update trains on are not "
                                 f"divisible by num_minibatches = {self.num_minibatches}")
        if self.mean_policy_envs and not self.train_envs:
            raise ValueError(f"mean_policy_fraction must leave a scene that samples; got "
                             f"{self.mean_policy_fraction} of {self.num_envs} scenes")

    def annealed(self, progress, gated_at=None):
        """How far the tightening schedules (d_max, the log-std cap) have moved, in [0, 1], at
        progress = t / T: over cost_limit_anneal of training, from the start or, with
        cost_limit_gate, from the progress gated_at at which the success gate opened (negative
        while it is shut)."""
        if self.cost_limit_gate > 0:
            moved = jnp.where(gated_at >= 0, (progress - gated_at) / self.cost_limit_anneal, 0.0)
        else:
            moved = progress / self.cost_limit_anneal
        return jnp.clip(moved, 0.0, 1.0)

    def cost_limit_at(self, progress, gated_at=None):
        """d_max at progress = t / T in [0, 1] (see annealed)."""
        if self.cost_limit_final is None:
            return self.cost_limit
        left = 1.0 - self.annealed(progress, gated_at)
        return self.cost_limit_final + (self.cost_limit - self.cost_limit_final) * left

    def log_std_cap_at(self, progress, gated_at=None, success=None):
        """The most the actor's log-std may be at progress = t / T (log_std_final set): it
        tightens on d_max's schedule (see annealed) or, with log_std_cap_by "success", as the
        training success rate rises from cost_limit_gate to CAP_FULL_SUCCESS."""
        if self.log_std_cap_by == "success":
            moved = jnp.clip((success - self.cost_limit_gate)
                             / (CAP_FULL_SUCCESS - self.cost_limit_gate), 0.0, 1.0)
        else:
            moved = self.annealed(progress, gated_at)
        return nets_lib.INIT_LOG_STD + (self.log_std_final - nets_lib.INIT_LOG_STD) * moved

    def weights(self) -> tuple[float, float]:
        """(m0, mf) after the algorithm's special case: PPO m = 1, PPO-Lagrangian m = 0.5."""
        if self.algorithm == "ppo":
            return 1.0, 1.0
        if self.algorithm == "ppo_lag":
            return 0.5, 0.5
        return self.m0, self.mf


def lambda_steps(env_steps_before, batch_size: int, every: int):
    """Multiplier steps due in an iteration that takes the env from env_steps_before to
    env_steps_before + batch_size: one per multiple of `every` crossed."""
    return (env_steps_before + batch_size) // every - env_steps_before // every


PRESETS: dict[str, dict[str, Any]] = {
    # The default at any num_envs: the update schedule is set in samples (rollouts of 16 steps,
    # longer below 2,048 scenes so that a batch holds at least 32,768 samples (default_rollout);
    # 4 epochs of 128-sample minibatches: 32 env steps per SGD step), the multiplier steps
    # once per 20,000 env steps on J_c averaged over the last ~20,000 env steps of episodes,
    # and d_max tightens from the paper's 25 to 4 (about 4 % colliding episodes; 2 on the capture task) over a
    # quarter of the budget once 20 % of the training episodes succeed, against standardised
    # cost advantages; the multiplier itself waits for that gate. Beyond 2,048 scenes the
    # budget and the multiplier's cadence scale with the batch (scaled_to_batch).
    "default": dict(num_steps=16, update_epochs=4, minibatch_size=128, cost_window=20_000,
                    stagger_episodes=True, cost_limit=25.0, cost_limit_final=4.0,
                    cost_limit_gate=0.2, cost_limit_anneal=0.25, lambda_waits_for_gate=True,
                    cost_advantage="standardize", total_env_steps=4_500_000),
    # Table 1 of the paper: 20,000 steps per update, minibatch 64, 40 update iterations.
    "paper": dict(num_steps=10, update_epochs=40, learning_rate=3e-4, entropy_coef=0.0,
                  clip=0.2, gamma=0.99, gae_lambda=0.95, cost_limit=25.0, lambda_init=0.001,
                  lambda_lr=0.035, lambda_method="adam", normalize_obs=False),
}


# Task (reward) fields each preset sets on top of task.TaskConfig's defaults.
TASK_PRESETS: dict[str, dict[str, Any]] = {
    # A collision also pays the shaping of the steps it skips; orientation weighs 4x Eq. 4's
    # default k (2e-3 per deg^2: 20 deg off in one angle costs 0.8 per step); the arm stops
    # where the grasp triggered while the gripper closes; the policy also sees where the
    # obstacle stands relative to the target.
    "default": dict(early_end_penalty=True, k_orientation=(2e-3, 2e-3, 2e-3), hold_at_grasp=True,
                    observe_obstacle=True, observe_actions=1, centre_tolerance=0.009),
    # The paper's success: both pads on the target once the gripper has closed.
    "paper": dict(success="capture"),
}


def preset_task(name: str, **overrides):
    """The task.TaskConfig of a preset: 'paper' is the paper's literal reward."""
    from mjx_grasp import task as cmdp

    if name not in TASK_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {tuple(TASK_PRESETS)}")
    return cmdp.TaskConfig(**{**TASK_PRESETS[name], **overrides})


# Reset-distribution fields each preset sets on top of task.ResetConfig's defaults.
# The default trains on ranges widened by 20 % of their width on each side, so the boundary set's
# corners lie well inside what training sees.
RESET_PRESETS: dict[str, dict[str, Any]] = {"default": dict(range_margin=0.2), "paper": {}}


def preset_reset(name: str, **overrides):
    """The task.ResetConfig of a preset's training env (evaluation always resets uniformly)."""
    from mjx_grasp import task as cmdp

    if name not in RESET_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {tuple(RESET_PRESETS)}")
    return cmdp.ResetConfig(**{**RESET_PRESETS[name],
                               **{k: v for k, v in overrides.items() if v is not None}})


# Domain randomisation of each preset's training scenes (evaluation is always nominal). The
# default trains with each episode's actions reaching the arm 0 or 1 control steps late (the
# policy observes its last action, task.observe_actions) and per-step noise on the observed
# target position: a real arm answers a command a step late, and without it the default policy
# collided in about half of its episodes under one step of latency.
RANDOMIZE_PRESETS: dict[str, dict[str, Any]] = {
    "default": dict(max_latency=1, obs_noise_target=0.005), "paper": {}}


def preset_randomize(name: str, **overrides):
    """The domain.RandomizeConfig of a preset's training scenes."""
    from mjx_grasp import domain

    if name not in RANDOMIZE_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {tuple(RANDOMIZE_PRESETS)}")
    return domain.RandomizeConfig(**{**RANDOMIZE_PRESETS[name], **overrides})


def preset_env(name: str = "default", task: dict | None = None, reset: dict | None = None,
               **fields):
    """The EnvConfig of a preset's task and training resets (with the TaskConfig fields `task`
    and the ResetConfig fields `reset` on top), with `fields` (num_envs, impl...) on top: what
    every learner of the comparison trains on."""
    from mjx_grasp.config import EnvConfig

    fields.setdefault("randomize", preset_randomize(name))
    return EnvConfig(task=preset_task(name, **(task or {})),
                     reset=preset_reset(name, **(reset or {})), **fields)


# The batch the default's budget and multiplier cadence were tuned at: 2,048 scenes x 16 steps.
DEFAULT_TUNED_BATCH = 2048 * 16


def scaled_to_batch(fields: dict) -> dict:
    """The default beyond its tuned batch: with s = batch / DEFAULT_TUNED_BATCH > 1, the budget
    and the env steps per multiplier step are s times the default's, so a run makes the same
    138 updates with the same 1.6 multiplier steps per J_c estimate; up to 2,048 scenes nothing
    changes. Fields set explicitly (in `fields`) are kept."""
    num_envs = fields.get("num_envs", TrainConfig.num_envs)
    scale = max(1.0, num_envs * fields["num_steps"] / DEFAULT_TUNED_BATCH)
    out = dict(fields)
    out.setdefault("total_env_steps", round(PRESETS["default"]["total_env_steps"] * scale))
    out.setdefault("lambda_update_every", round(TrainConfig.lambda_update_every * scale))
    return out


def default_rollout(num_envs: int) -> int:
    """The default's rollout length: 16 steps from 2,048 scenes on, longer below, so that an
    update never holds fewer than DEFAULT_TUNED_BATCH samples (at 64 scenes, 16-step rollouts
    would give every SGD step of an update the same 64 episodes)."""
    return max(PRESETS["default"]["num_steps"], -(-DEFAULT_TUNED_BATCH // max(1, num_envs)))


#: How the default updates on each kind of device, over the same samples and epochs. "cpu": 256
#: minibatches of 128 per 32,768-sample batch, 1,024 sequential SGD steps an iteration, a shape 2
#: cores are fast at; "gpu": minibatches of 512 with the step size x2 (sqrt of the 4x batch), 4x
#: fewer sequential steps, which a GPU runs in about the time of one.
UPDATE_SCHEDULES: dict[str, dict[str, Any]] = {
    "cpu": {}, "gpu": dict(minibatch_size=512, learning_rate=6e-4)}


def update_schedule(backend: str, platform: str) -> str:
    """The default's update schedule for a run on `backend` ("mjx" | "native") with JAX on
    `platform` ("gpu", "cpu", ...): the GPU one where MJX steps on a GPU, else the CPU one."""
    return "gpu" if backend == "mjx" and platform == "gpu" else "cpu"


def preset(name: str, schedule: str = "cpu", **overrides) -> TrainConfig:
    """The TrainConfig of a preset; `schedule` (UPDATE_SCHEDULES) shapes the default's update,
    fields given in `overrides` (not None) win over both."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {tuple(PRESETS)}")
    if schedule not in UPDATE_SCHEDULES:
        raise ValueError(f"unknown update schedule {schedule!r}; choose one of {tuple(UPDATE_SCHEDULES)}")
    given = {k: v for k, v in overrides.items() if v is not None}
    if name == "default":
        fields = {k: v for k, v in PRESETS[name].items() if k != "total_env_steps"}
        fields.update(UPDATE_SCHEDULES[schedule])
        fields["num_steps"] = default_rollout(given.get("num_envs", TrainConfig.num_envs))
        fields = scaled_to_batch({**fields, **given})
    else:
        fields = {**PRESETS[name], **given}
    if name == "paper":
        # 20,000 steps per update and minibatches of about 64, whatever the number of envs.
        num_envs = fields.get("num_envs", TrainConfig.num_envs)
        fields["num_steps"] = max(1, round(20_000 / num_envs))
        batch = num_envs * fields["num_steps"]
        mb = max(1, batch // 64)
        while batch % mb:
            mb -= 1
        fields["num_minibatches"] = mb
    return TrainConfig(**fields)
