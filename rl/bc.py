"""Behaviour-cloning warm start: the policy learns the conformal MPC's actions before PPO-Lagrangian.

DAgger (Ross et al. 2011): each round rolls the environments out, driven by the MPC with probability
``beta`` (per episode) and by the student's mean action otherwise, and labels every visited state with the
MPC's action; the student is fitted to all rounds' data (whole 30-step sequences, so its GRU learns too).
``beta`` decays from 1, so later rounds visit the states the student itself reaches.

The MPC sees only the robot's observation through its own uncertainty pipeline, updated every step
whoever drives, so its radii and plans stay current (as under the safety fallback).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from planners import EpisodeInfo
from planners.mpc import ConformalMPC, MPCConfig

from .config import CloneConfig
from .env import SafeCrowdVectorEnv
from .network import CrowdNavNet, observation_tensors


class WarmStartStopped(KeyboardInterrupt):
    """A stop request between DAgger rounds. Nothing is checkpointed before the warm start ends (its
    teachers' solver states are not saved), so the run has nothing to resume: it starts again."""

    def __init__(self, finished_rounds: int, rounds: int):
        super().__init__(f"stopped after {finished_rounds} of {rounds} behaviour-cloning rounds")
        self.finished_rounds = finished_rounds
        self.rounds = rounds


class MPCTeacher:
    """One conformal MPC per environment, reset with each new episode."""

    def __init__(self, env: SafeCrowdVectorEnv, seed: int):
        cfg = env.world.config
        self.info = EpisodeInfo(
            scenario=env.scenario.name,
            dt=cfg.dt,
            time_limit=cfg.time_limit,
            robot_radius=cfg.robot.radius,
            v_max=cfg.robot.v_max,
        )
        self.experts = [ConformalMPC(config=MPCConfig(realtime=False)) for _ in range(env.num_envs)]
        self.seed = seed
        self.episodes = 0
        self.restart(np.arange(env.num_envs))

    def restart(self, envs: np.ndarray) -> None:
        for b in envs:
            self.experts[b].reset(self.seed + self.episodes, self.info)
            self.episodes += 1

    def actions(self, env: SafeCrowdVectorEnv) -> np.ndarray:
        view = env.world.observe()
        return np.stack([mpc.act(view[b]) for b, mpc in enumerate(self.experts)])


def clone(
    policy: CrowdNavNet,
    env: SafeCrowdVectorEnv,
    config: CloneConfig,
    num_steps: int,
    seed: int,
    log: Callable[[str], None] = print,
    stop: Callable[[], bool] = lambda: False,
) -> list[dict]:
    """Fit ``policy``'s mean action to the MPC's by DAgger; returns one log row per round.

    Leaves ``env`` wherever the last round ended (the caller resets it). ``stop`` is polled between
    rounds: :class:`WarmStartStopped` there (a run stopped there starts again; nothing is saved)."""
    rng = np.random.default_rng(seed)
    optimizer = torch.optim.Adam([p for n, p in policy.named_parameters() if n != "log_std"], lr=config.lr)
    teacher = MPCTeacher(env, seed)
    obs, _ = env.reset(seed=seed + 1)
    B = env.num_envs
    mpc_drives = np.ones(B, dtype=bool)
    starts = np.ones(B, dtype=bool)
    state = policy.initial_state(B)
    data: list[dict[str, torch.Tensor]] = []
    rows = []
    for round_index in range(config.rounds):
        if stop():
            raise WarmStartStopped(round_index, config.rounds)
        beta = config.beta_decay**round_index
        seq = {"humans": [], "mask": [], "robot": [], "starts": [], "target": [], "state": state.clone()}
        outcomes, costs = [], []
        for _ in range(num_steps):
            humans, mask, robot = observation_tensors(obs)
            target = teacher.actions(env)
            with torch.no_grad():
                mean, _, state = policy(humans[None], mask[None], robot[None], state, torch.from_numpy(starts)[None])
            action = np.where(mpc_drives[:, None], target, mean[0].numpy())
            for key, value in (
                ("humans", humans),
                ("mask", mask),
                ("robot", robot),
                ("starts", torch.from_numpy(starts.copy())),
                ("target", torch.from_numpy(target)),
            ):
                seq[key].append(value)
            obs, _, terminated, truncated, info = env.step(action)
            starts = terminated | truncated
            if starts.any():
                ended = np.flatnonzero(starts)
                outcomes.extend(int(info["episode"]["outcome"][b]) for b in ended)
                costs.extend(float(info["episode"]["cost"][b]) for b in ended)
                teacher.restart(ended)
                mpc_drives[ended] = rng.random(len(ended)) < beta
        data.append({k: (torch.stack(v) if isinstance(v, list) else v) for k, v in seq.items()})
        loss = _fit(policy, optimizer, data, config, rng)
        outcomes_arr = np.array(outcomes)
        row = {
            "round": round_index + 1,
            "beta": beta,
            "bc_loss": loss,
            "success_rate": float(np.mean(outcomes_arr == 1)) if outcomes else float("nan"),
            "collision_rate": float(np.mean(outcomes_arr == 2)) if outcomes else float("nan"),
            "episode_cost": float(np.mean(costs)) if costs else float("nan"),
        }
        rows.append(row)
        log(
            f"behaviour cloning round {row['round']}/{config.rounds}: beta {beta:.2f}, loss {loss:.4f}, "
            f"SR {row['success_rate']:.2f}, CR {row['collision_rate']:.2f}, cost {row['episode_cost']:.2f}"
        )
    return rows


def _fit(
    policy: CrowdNavNet,
    optimizer: torch.optim.Optimizer,
    data: list[dict],
    config: CloneConfig,
    rng: np.random.Generator,
) -> float:
    """``epochs`` passes of mean-squared error between the policy's mean and the MPC's action."""
    index = [(r, b) for r, chunk in enumerate(data) for b in range(chunk["robot"].shape[1])]
    total, count = 0.0, 0
    for _ in range(config.epochs):
        order = rng.permutation(len(index))
        for start in range(0, len(order), config.minibatch):
            picked = [index[i] for i in order[start : start + config.minibatch]]
            losses = []
            for r in sorted({r for r, _ in picked}):
                envs = torch.tensor([b for rr, b in picked if rr == r])
                chunk = data[r]
                mean, _, _ = policy(
                    chunk["humans"][:, envs],
                    chunk["mask"][:, envs],
                    chunk["robot"][:, envs],
                    chunk["state"][envs],
                    chunk["starts"][:, envs],
                )
                losses.append(((mean - chunk["target"][:, envs].float()) ** 2).sum(-1).mean())
            loss = torch.stack(losses).mean()
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
            total += loss.item()
            count += 1
    return total / max(count, 1)
