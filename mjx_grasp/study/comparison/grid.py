"""The comparison's method grid: which methods, with which training flags, labels and colours,
and what the paper reports for them.

Methods (DEFAULT_METHODS is the default grid; `--methods all` adds brax_sac and the sweep points):

    ppo       PPO, no multiplier (m = 1)
    ppo_lag   PPO-Lagrangian, Adam-stepped multiplier, fixed m = 0.5
    pid_lag   PPO-Lagrangian, PID multiplier (--lambda-method pid), fixed m = 0.5
    dwl_ppo   DWL-PPO, Adam multiplier, m(t) rising linearly from m0 to mf (TrainConfig's defaults)
    optlayer  PPO whose actions pass through the OptLayer QP projection
    td3, ddpg, sac   experiments/train_offpolicy.py (one off-policy core)
    brax_sac  brax's SAC, unchanged, through mjx_grasp.envs.brax_env (experiments/train_brax_sac.py;
              GPU only)
    dwl_ppo_m<m0>_mf<mf>, dwl_ppo_d<d_max>, ppo_lag_d<d_max>, pid_lag_x<gain scale>   sweep points

A method is its script and flags; everything else about a run (its cost limit included) is read
back from the configuration the run records.
"""

from __future__ import annotations

TRAIN = "experiments/train.py"
OFFPOLICY = "experiments/train_offpolicy.py"
BRAX_SAC = "experiments/train_brax_sac.py"

METHODS: dict[str, dict] = {
    "ppo": dict(label="PPO", flags=["--algorithm", "ppo"]),
    "ppo_lag": dict(label="PPO-Lag (Adam)", flags=["--algorithm", "ppo_lag", "--lambda-method", "adam"]),
    "pid_lag": dict(label="PPO-Lag (PID)", flags=["--algorithm", "ppo_lag", "--lambda-method", "pid"]),
    "dwl_ppo": dict(label="DWL-PPO", flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam"]),
    "optlayer": dict(label="OptLayer (PPO + QP projection)",
                     flags=["--algorithm", "ppo", "--action-projection", "optlayer"]),
    "td3": dict(label="TD3", script=OFFPOLICY, flags=["--algorithm", "td3"]),
    "ddpg": dict(label="DDPG", script=OFFPOLICY, flags=["--algorithm", "ddpg"]),
    "sac": dict(label="SAC", script=OFFPOLICY, flags=["--algorithm", "sac"]),
    # brax's own SAC through the brax adapter: MJX, so a GPU; brax logs evaluations only.
    "brax_sac": dict(label="SAC (brax, MJX on a GPU)", script=BRAX_SAC, flags=[], gpu_only=True,
                     eval_curves=True),
    # Sweep points: m0/mf ((0.5, 0.5) is ppo_lag, TrainConfig's (m0, mf) dwl_ppo) and d_max.
    "dwl_ppo_m0.8_mf0.2": dict(label="DWL-PPO m 0.8->0.2",
                               flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam",
                                      "--m0", "0.8", "--mf", "0.2"]),
    "dwl_ppo_m0.05_mf0.95": dict(label="DWL-PPO m 0.05->0.95",
                                 flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam",
                                        "--m0", "0.05", "--mf", "0.95"]),
    "dwl_ppo_d10": dict(label="DWL-PPO d_max 10",
                        flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam", "--cost-limit", "10"]),
    "dwl_ppo_d50": dict(label="DWL-PPO d_max 50",
                        flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam", "--cost-limit", "50"]),
    "ppo_lag_d10": dict(label="PPO-Lag d_max 10",
                        flags=["--algorithm", "ppo_lag", "--lambda-method", "adam", "--cost-limit", "10"]),
    "dwl_ppo_m0.35_mf0.65": dict(label="DWL-PPO m 0.35->0.65",
                                 flags=["--algorithm", "dwl_ppo", "--lambda-method", "adam",
                                        "--m0", "0.35", "--mf", "0.65"]),
    "ppo_lag_d50": dict(label="PPO-Lag d_max 50",
                        flags=["--algorithm", "ppo_lag", "--lambda-method", "adam", "--cost-limit", "50"]),
    # PID gains scaled down from TrainConfig's default, which overshoots here (the report's
    # max lambda column), towards the range Adam's multiplier reaches.
    "pid_lag_x0.03": dict(label="PPO-Lag (PID, gains x0.03)",
                          flags=["--algorithm", "ppo_lag", "--lambda-method", "pid",
                                 "--pid-gains", "0.003,0.0003,0.0003"]),
    "pid_lag_x0.1": dict(label="PPO-Lag (PID, gains x0.1)",
                         flags=["--algorithm", "ppo_lag", "--lambda-method", "pid",
                                "--pid-gains", "0.01,0.001,0.001"]),
}
DEFAULT_METHODS = ("ppo", "ppo_lag", "pid_lag", "dwl_ppo", "optlayer", "td3", "ddpg", "sac")
SWEEP_PREFIXES = ("dwl_ppo_m", "dwl_ppo_d", "ppo_lag_d", "pid_lag_x")
COLORS = {"ppo": "tab:gray", "ppo_lag": "tab:blue", "pid_lag": "tab:green", "dwl_ppo": "tab:red",
          "dwl_ppo_m0.8_mf0.2": "tab:purple", "optlayer": "tab:olive", "td3": "tab:brown",
          "ddpg": "tab:pink", "sac": "tab:cyan", "dwl_ppo_m0.05_mf0.95": "darkred",
          "dwl_ppo_d10": "salmon", "dwl_ppo_d50": "maroon", "ppo_lag_d10": "navy",
          "dwl_ppo_m0.35_mf0.65": "orangered", "ppo_lag_d50": "steelblue", "pid_lag_x0.03": "limegreen",
          "pid_lag_x0.1": "darkgreen"}
ISSUE_SEEDS = 10  # seeds per method the issue asks for

# The paper's protocol (Table 1 and its evaluation): one update per PAPER_UPDATE env steps.
PAPER_UPDATE = 20_000
PAPER_PROTOCOL = dict(seeds=10, eval_episodes=100, update_epochs=40, minibatch_size=64)
# Paper Table 2 (PyBullet); "convergence episode" read as updates of PAPER_UPDATE env steps.
PAPER_TABLE2 = {
    "SAC": dict(reward=-165, cost=180, convergence=None),
    "DDPG": dict(reward=45, cost=150, convergence=None),
    "TD3": dict(reward=-215, cost=208, convergence=None),
    "PPO": dict(reward=1012, cost=0, convergence=70),
    "DWL-PPO": dict(reward=1023, cost=0, convergence=22),
    "OptLayer": dict(reward=None, cost="~0", convergence="~80"),  # read off the paper's Fig. 3-4
}
PAPER_FOR = {"ppo": "PPO", "dwl_ppo": "DWL-PPO", "sac": "SAC", "ddpg": "DDPG", "td3": "TD3",
             "optlayer": "OptLayer"}


def run_name(method: str, seed: int) -> str:
    return f"{method}_s{seed}"


def script(method: str) -> str:
    return METHODS[method].get("script", TRAIN)


def is_sweep(method: str) -> bool:
    return method.startswith(SWEEP_PREFIXES)


def family(method: str) -> str:
    """The group a method's wall-clock is compared within."""
    if script(method) == OFFPOLICY:
        return "off-policy"
    if script(method) == BRAX_SAC:
        return "brax's SAC"
    return "OptLayer" if "--action-projection" in METHODS[method]["flags"] else "PPO family"


def select(spec: str) -> list[str]:
    """'all' or comma-separated method names, in the order given."""
    if spec.strip() == "all":
        return list(METHODS)
    return [m.strip() for m in spec.split(",") if m.strip()]
