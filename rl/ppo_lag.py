"""PPO-Lagrangian for crowd navigation: the paper's learner, in one file that reads top to bottom.

    config -> environments -> networks -> loop { rollout, bootstrap, GAE x 2, lambda step, PPO epochs }

- Policy: :class:`~rl.network.CrowdNavNet` (actor + reward critic); a second network of the same kind is
  the cost critic, with its own optimiser and learning rate.
- Advantages: reward and cost each by GAE; the reward advantage is standardised, the cost advantage
  centred (``cost_advantage="standardise"``: standardised too, as in the authors' code); the actor
  follows the clipped surrogate of ``(A_r - lambda A_c) / (1 + lambda)``.
- Lagrange multiplier: before each policy update, ``lambda <- max(0, lambda + lr_lambda (J_c - limit))``
  with ``J_c`` the mean cost of the last ``lambda_window`` finished episodes. A rollout in which no episode
  finished leaves lambda as it is. ``lagrangian=False`` keeps lambda at 0 (plain PPO).
- Truncated episodes (time limit) are bootstrapped with both critics' values of their last observation.
- Recurrence: minibatches are whole 30-step sequences of a subset of environments, replayed from the GRU
  state stored at the start of the rollout; the state is zeroed where an episode starts.
- Checkpoints (every ``checkpoint_minutes``, and at the end) hold the networks, optimisers, lambda, the
  environments' full state and every random generator, so ``resume`` continues the same run: the
  resumed curve equals the uninterrupted one on the same machine and thread count.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import pickle
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
import torch

from common import atomic_output, write_atomic
from common.threads import one_thread_pool
from sim.world import COLLISION, SUCCESS, TIMEOUT

from .bc import clone
from .config import TrainConfig, network_config
from .env import EnvConfig, SafeCrowdVectorEnv
from .network import CrowdNavNet, observation_tensors


# ---------------------------------------------------------------------------------------------- math
def gae(
    rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor, gamma: float, lam: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimates and returns, (T, B) each.

    ``dones[t]`` is True when the episode ended at step t (the next observation starts a new one);
    truncated steps carry their bootstrap value in ``rewards`` already. ``last_value`` (B,) is the value of
    the observation after the last step.
    """
    T = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(last_value)
    for t in reversed(range(T)):
        next_value = last_value if t == T - 1 else values[t + 1]
        live = 1.0 - dones[t].float()
        delta = rewards[t] + gamma * next_value * live - values[t]
        running = delta + gamma * lam * live * running
        advantages[t] = running
    return advantages, advantages + values


def combined_advantage(adv_reward: torch.Tensor, adv_cost: torch.Tensor, multiplier: float) -> torch.Tensor:
    """``(A_r - lambda A_c) / (1 + lambda)``: the Lagrangian's advantage, its scale kept as lambda grows."""
    return (adv_reward - multiplier * adv_cost) / (1.0 + multiplier)


def standardise(advantages: torch.Tensor) -> torch.Tensor:
    """Zero mean, unit standard deviation (an all-zero batch stays all zeros)."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def scale_cost_advantage(adv_cost: torch.Tensor, scaling: str) -> torch.Tensor:
    """The cost advantage centred (``"centre"``) or standardised (``"standardise"``); see
    :attr:`rl.config.TrainConfig.cost_advantage`."""
    if scaling == "centre":
        return adv_cost - adv_cost.mean()
    if scaling == "standardise":
        return standardise(adv_cost)
    raise ValueError(f"unknown cost advantage scaling {scaling!r}")


def speed_beyond_bound(speed: torch.Tensor, v_max: float) -> torch.Tensor:
    """mean(max(0, |mu| - v_max)^2) over the means' speeds ``speed`` (|mu|): how far the means lie outside the
    disk of commands the world drives (:attr:`TrainConfig.speed_bound_coef`)."""
    return (speed - v_max).clamp(min=0).square().mean()


def lagrange_step(multiplier: float, mean_episode_cost: float | None, limit: float, lr: float) -> float:
    """Projected gradient ascent on lambda: up when the cost is over the limit, down (to 0) when under.
    ``mean_episode_cost`` None (no finished episode) leaves lambda unchanged."""
    if mean_episode_cost is None or not math.isfinite(mean_episode_cost):
        return multiplier
    return max(0.0, multiplier + lr * (mean_episode_cost - limit))


# ---------------------------------------------------------------------------------------------- helpers


def make_networks(config: TrainConfig, env: SafeCrowdVectorEnv) -> tuple[CrowdNavNet, CrowdNavNet]:
    net_cfg = network_config(config)
    F = env.single_observation_space["humans"].shape[-1]
    R = env.single_observation_space["robot"].shape[-1]
    return CrowdNavNet(F, R, net_cfg, with_actor=True), CrowdNavNet(F, R, net_cfg, with_actor=False)


@dataclass
class EpisodeStats:
    """Finished training episodes (a window for lambda, and counts for the logs)."""

    window: int
    costs: collections.deque = None
    recent: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.costs = collections.deque(maxlen=self.window)

    def add(self, episode: dict, ended: np.ndarray) -> None:
        for b in np.flatnonzero(ended):
            record = {k: float(v[b]) for k, v in episode.items()}
            self.costs.append(record["cost"])
            self.recent.append(record)

    def take_recent(self) -> list[dict]:
        out, self.recent = self.recent, []
        return out

    def mean_cost(self) -> float | None:
        return float(np.mean(self.costs)) if self.costs else None


# ---------------------------------------------------------------------------------------------- training
class Trainer:
    """One training run: :meth:`run` trains to ``total_steps``, checkpointing into ``out_dir``."""

    def __init__(
        self,
        config: TrainConfig,
        out_dir: str | Path,
        predictor=None,
        log: Callable[[str], None] = print,
        start_weights: bool = True,
    ):
        """``start_weights`` False: leave the weights fresh even with ``init_from`` (a resume loads its own)."""
        self.config = c = config
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.log = log
        torch.set_num_threads(c.torch_threads)
        numba.set_num_threads(min(c.torch_threads, numba.config.NUMBA_NUM_THREADS))  # the env's kernels too
        torch.manual_seed(c.seed)
        self.env = SafeCrowdVectorEnv(c.env, c.num_envs, predictor=predictor)
        self.v_max = float(self.env.single_action_space.high[0])
        self.policy, self.cost_critic = make_networks(c, self.env)
        if c.init_from is not None and start_weights:
            load_start_weights(self.policy, c.init_from)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=c.lr, eps=1e-5)
        self.cost_optimizer = torch.optim.Adam(self.cost_critic.parameters(), lr=c.cost_lr, eps=1e-5)
        self.multiplier = c.lambda_init if c.lagrangian else 0.0
        # plain PPO (λ = 0) never reads the cost critic, so it neither runs it in rollouts nor trains it
        # (its update is more than half of an update's time); the policy's training is the same to the bit
        # either way (tested)
        self.trains_cost_critic = c.lagrangian
        # the cost critic trains on a thread of its own beside the policy when torch runs on one thread
        # (the same numbers as in turn; False: always in turn)
        self.cost_critic_side_by_side = True
        self._side_thread: ThreadPoolExecutor | None = None  # the pool it last ran on
        self.iteration = 0
        self.global_step = 0
        self.stats = EpisodeStats(c.lambda_window)
        self.history: list[dict] = []
        obs, _ = self.env.reset(seed=c.seed)
        self.obs = obs
        self.starts = np.ones(c.num_envs, dtype=bool)
        self.state = self.policy.initial_state(c.num_envs)
        self.cost_state = self.cost_critic.initial_state(c.num_envs)
        self.elapsed = 0.0
        self.bc_history: list[dict] = []

    # ------------------------------------------------------------------ rollout
    def rollout(self) -> dict[str, torch.Tensor]:
        """``num_steps`` steps of every environment with the current stochastic policy."""
        c, env = self.config, self.env
        T, B = c.num_steps, c.num_envs
        H, F = env.single_observation_space["humans"].shape
        buf = {
            "humans": torch.zeros(T, B, H, F),
            "mask": torch.zeros(T, B, H, dtype=torch.bool),
            "robot": torch.zeros(T, B, env.single_observation_space["robot"].shape[0]),
            "starts": torch.zeros(T, B, dtype=torch.bool),
            "actions": torch.zeros(T, B, 2),
            "logprobs": torch.zeros(T, B),
            "values": torch.zeros(T, B),
            "cost_values": torch.zeros(T, B),
            "rewards": torch.zeros(T, B),
            "costs": torch.zeros(T, B),
            "dones": torch.zeros(T, B, dtype=torch.bool),
            "state": self.state.clone(),
            "cost_state": self.cost_state.clone(),
        }
        for t in range(T):
            humans, mask, robot = observation_tensors(self.obs)
            starts = torch.from_numpy(self.starts)
            buf["humans"][t], buf["mask"][t], buf["robot"][t], buf["starts"][t] = humans, mask, robot, starts
            with torch.no_grad():
                mean, value, state = self.policy(humans[None], mask[None], robot[None], self.state, starts[None])
                cost_value, cost_state = self._cost_values(humans, mask, robot, self.cost_state, starts[None])
                dist = self.policy.distribution(mean[0])
                action = dist.sample()
                buf["logprobs"][t] = dist.log_prob(action).sum(-1)
            buf["actions"][t], buf["values"][t], buf["cost_values"][t] = action, value[0], cost_value[0]
            obs, reward, terminated, truncated, info = env.step(action.numpy())
            reward = torch.from_numpy(np.asarray(reward, dtype=np.float32)).clone()
            cost = torch.from_numpy(np.asarray(info["cost"], dtype=np.float32)).clone()
            if truncated.any():  # bootstrap the time limit with both critics' values of the last observation
                rows = np.flatnonzero(truncated)
                last = {k: v[rows] for k, v in info["final_obs"].items()}
                h, m, r = observation_tensors(last)
                no_start = torch.zeros(1, len(rows), dtype=torch.bool)
                with torch.no_grad():
                    _, v_last, _ = self.policy(h[None], m[None], r[None], state[rows], no_start)
                    c_last, _ = self._cost_values(h, m, r, cost_state[rows], no_start)
                reward[rows] += c.gamma * v_last[0]
                cost[rows] += c.cost_gamma * c_last[0]
            done = terminated | truncated
            buf["rewards"][t], buf["costs"][t], buf["dones"][t] = reward, cost, torch.from_numpy(done)
            if done.any():
                self.stats.add(info["episode"], done)
            self.obs, self.starts, self.state, self.cost_state = obs, done, state, cost_state
        with torch.no_grad():
            humans, mask, robot = observation_tensors(self.obs)
            starts = torch.from_numpy(self.starts)[None]
            _, last_value, _ = self.policy(humans[None], mask[None], robot[None], self.state, starts)
            last_cost_value, _ = self._cost_values(humans, mask, robot, self.cost_state, starts)
        buf["last_value"], buf["last_cost_value"] = last_value[0], last_cost_value[0]
        self.global_step += T * B
        return buf

    def _cost_values(self, humans, mask, robot, cost_state, starts):
        """The cost critic's values (1, B) and next state for one step, or zeros and the state unchanged when
        nothing reads them (plain PPO)."""
        if not self.trains_cost_critic:
            return torch.zeros(1, humans.shape[0]), cost_state
        _, value, state = self.cost_critic(humans[None], mask[None], robot[None], cost_state, starts)
        return value, state

    # ------------------------------------------------------------------ update
    def update(self, buf: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        adv_r, ret_r = gae(buf["rewards"], buf["values"], buf["dones"], buf["last_value"], c.gamma, c.gae_lambda)
        adv_c, ret_c = gae(
            buf["costs"], buf["cost_values"], buf["dones"], buf["last_cost_value"], c.cost_gamma, c.cost_gae_lambda
        )
        adv_r = standardise(adv_r)
        cost_advantage_std = float(adv_c.std())
        adv_c = scale_cost_advantage(adv_c, c.cost_advantage)
        # lambda moves first, from the costs of the episodes that just finished, then the policy follows it
        if c.lagrangian:
            self.multiplier = lagrange_step(self.multiplier, self.stats.mean_cost(), c.cost_limit, c.lambda_lr)
        advantages = combined_advantage(adv_r, adv_c, self.multiplier)
        if c.anneal_lr:
            frac = c.lr_fraction(self.iteration)
            for group in self.optimizer.param_groups:
                group["lr"] = frac * c.lr
            for group in self.cost_optimizer.param_groups:
                group["lr"] = frac * c.cost_lr

        B = c.num_envs
        per_batch = B // c.minibatches
        sums = collections.defaultdict(float)
        if self.trains_cost_critic:
            sums["cost_value_loss"] = 0.0  # first, as the log has always had it
        count = 0
        for _ in range(c.epochs):
            order = torch.randperm(B)
            batches = [order[start : start + per_batch] for start in range(0, B, per_batch)]
            cost_losses = self._cost_critic_epoch(buf, ret_c, batches) if self.trains_cost_critic else None
            for envs in batches:
                seq = {k: buf[k][:, envs] for k in ("humans", "mask", "robot", "starts")}
                mean, value, _ = self.policy(
                    seq["humans"], seq["mask"], seq["robot"], buf["state"][envs], seq["starts"]
                )
                dist = self.policy.distribution(mean)
                logprob = dist.log_prob(buf["actions"][:, envs]).sum(-1)
                log_ratio = logprob - buf["logprobs"][:, envs]
                ratio = log_ratio.exp()
                adv = advantages[:, envs]
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - c.clip, 1 + c.clip) * adv).mean()
                old_value = buf["values"][:, envs]
                clipped = old_value + (value - old_value).clamp(-c.clip, c.clip)
                value_loss = 0.5 * torch.max((value - ret_r[:, envs]) ** 2, (clipped - ret_r[:, envs]) ** 2).mean()
                entropy = dist.entropy().sum(-1).mean()
                speed = torch.linalg.vector_norm(mean, dim=-1)
                speed_bound_loss = speed_beyond_bound(speed, self.v_max)
                self.optimizer.zero_grad()
                if self.iteration < c.critic_warmup:
                    # the critic learns the warm-started actor's values first; the trunk it shares with the
                    # actor is left out, so the actor keeps its warm start to the bit
                    (c.value_coef * value_loss).backward(inputs=self.policy.critic_head_parameters())
                else:
                    loss = policy_loss + c.value_coef * value_loss - c.entropy_coef * entropy
                    if c.speed_bound_coef:
                        loss = loss + c.speed_bound_coef * speed_bound_loss
                    loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), c.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - log_ratio).mean().item()
                    sums["clipfrac"] += ((ratio - 1).abs() > c.clip).float().mean().item()
                sums["policy_loss"] += policy_loss.item()
                sums["value_loss"] += value_loss.item()
                sums["entropy"] += entropy.item()
                sums["speed_bound_loss"] += speed_bound_loss.item()
                sums["mean_speed"] += speed.mean().item()
                sums["approx_kl"] += approx_kl
                count += 1
            if cost_losses is not None:
                for loss in cost_losses.result():
                    sums["cost_value_loss"] += loss
            if c.target_kl is not None and approx_kl > c.target_kl:
                break
        out = {k: v / max(count, 1) for k, v in sums.items()}
        out["cost_advantage_std"] = cost_advantage_std
        var = ret_r.var()
        out["explained_variance"] = float(1 - (ret_r - buf["values"]).var() / var) if var > 0 else float("nan")
        return out

    def _cost_critic_epoch(self, buf: dict, returns: torch.Tensor, batches: list[torch.Tensor]) -> Future:
        """One epoch of the cost critic's regression on ``batches``, the policy's minibatches. Nothing of
        it feeds the policy's epoch (the advantages were fixed before), so with torch on one thread it runs
        on a thread of its own while the policy trains: the same single-threaded work on the same inputs,
        the same numbers (tested), in about the time of the longer of the two on two cores. The result:
        its minibatch losses, in order."""
        if self.cost_critic_side_by_side and torch.get_num_threads() == 1:
            self._side_thread = one_thread_pool(1)
            return self._side_thread.submit(self._regress_cost_critic, buf, returns, batches)
        done = Future()
        done.set_result(self._regress_cost_critic(buf, returns, batches))
        return done

    def _regress_cost_critic(self, buf: dict, returns: torch.Tensor, batches: list[torch.Tensor]) -> list[float]:
        c = self.config
        losses = []
        for envs in batches:
            _, cost_value, _ = self.cost_critic(
                buf["humans"][:, envs],
                buf["mask"][:, envs],
                buf["robot"][:, envs],
                buf["cost_state"][envs],
                buf["starts"][:, envs],
            )
            cost_loss = 0.5 * ((cost_value - returns[:, envs]) ** 2).mean()
            self.cost_optimizer.zero_grad()
            cost_loss.backward()
            torch.nn.utils.clip_grad_norm_(self.cost_critic.parameters(), c.max_grad_norm)
            self.cost_optimizer.step()
            losses.append(cost_loss.item())
        return losses

    # ------------------------------------------------------------------ loop
    def run(
        self,
        progress: Callable[[int, int, dict], None] | None = None,
        stop: Callable[[], bool] = lambda: False,
        writer=None,
    ) -> list[dict]:
        """Train until ``total_steps``; returns the per-iteration history (also in ``history.jsonl``)."""
        c = self.config
        if c.bc.rounds and not self.bc_history and self.iteration == 0:
            self.warm_start(stop)
        last_checkpoint = time.monotonic()
        while self.iteration < c.iterations:
            if stop():
                self.save()
                raise KeyboardInterrupt
            started = time.perf_counter()
            buf = self.rollout()
            rollout_time = time.perf_counter() - started
            losses = self.update(buf)
            self.iteration += 1
            step_time = time.perf_counter() - started
            self.elapsed += step_time
            row = self._log_row(buf, losses, rollout_time, step_time)
            if c.eval_every and (self.iteration % c.eval_every == 0 or self.iteration == c.iterations):
                row.update(
                    evaluate_policy(
                        self.policy, c.env, c.eval_episodes, seed=10_000 + c.seed, predictor=self.env.predictor
                    )
                )
            self.history.append(row)
            if writer is not None:
                for key, value in row.items():
                    if key not in ("iteration", "step") and isinstance(value, float) and math.isfinite(value):
                        writer.add_scalar(key, value, self.global_step)
            if progress is not None:
                progress(self.global_step, c.iterations * c.batch_size, row)
            if time.monotonic() - last_checkpoint > 60 * c.checkpoint_minutes:
                self.save()
                last_checkpoint = time.monotonic()
        self.save()
        return self.history

    def warm_start(self, stop: Callable[[], bool] = lambda: False) -> None:
        """Behaviour cloning from the MPC (:mod:`rl.bc`), then fresh episodes for PPO; checkpointed."""
        c = self.config
        started = time.perf_counter()
        self.bc_history = clone(self.policy, self.env, c.bc, c.num_steps, seed=c.seed, log=self.log, stop=stop)
        self.elapsed += time.perf_counter() - started
        self.obs, _ = self.env.reset(seed=c.seed)
        self.starts[:] = True
        self.state = self.policy.initial_state(c.num_envs)
        self.cost_state = self.cost_critic.initial_state(c.num_envs)
        self.save()

    def _log_row(self, buf: dict, losses: dict, rollout_time: float, step_time: float) -> dict:
        c = self.config
        episodes = self.stats.take_recent()
        row = {
            "iteration": self.iteration,
            "step": self.global_step,
            "lambda": float(self.multiplier),
            "cost_limit": float(c.cost_limit),
            "lr": float(self.optimizer.param_groups[0]["lr"]),
            "sps": c.batch_size / step_time,
            "rollout_sps": c.batch_size / rollout_time,
            "episodes": float(len(episodes)),
            **losses,
        }
        if episodes:
            outcomes = np.array([e["outcome"] for e in episodes])
            row.update(
                {
                    "episode_return": float(np.mean([e["return"] for e in episodes])),
                    "episode_cost": float(np.mean([e["cost"] for e in episodes])),
                    "episode_length": float(np.mean([e["length"] for e in episodes])),
                    "success_rate": float(np.mean(outcomes == SUCCESS)),
                    "collision_rate": float(np.mean(outcomes == COLLISION)),
                    "timeout_rate": float(np.mean(outcomes == TIMEOUT)),
                }
            )
        return row

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "config": config_to_dict(self.config),
            "iteration": self.iteration,
            "global_step": self.global_step,
            "elapsed": self.elapsed,
            "multiplier": self.multiplier,
            "policy": self.policy.state_dict(),
            "cost_critic": self.cost_critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "cost_optimizer": self.cost_optimizer.state_dict(),
            "env": self.env.state_dict(),
            "obs": self.obs,
            "starts": self.starts,
            "state": self.state,
            "cost_state": self.cost_state,
            "episode_costs": list(self.stats.costs),
            "torch_rng": torch.get_rng_state(),
            "history": self.history,
            "bc_history": self.bc_history,
        }

    def load_state_dict(self, state: dict) -> None:
        self.iteration, self.global_step = state["iteration"], state["global_step"]
        self.elapsed, self.multiplier = state["elapsed"], state["multiplier"]
        self.policy.load_state_dict(state["policy"])
        self.cost_critic.load_state_dict(state["cost_critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.cost_optimizer.load_state_dict(state["cost_optimizer"])
        self.env.load_state_dict(state["env"])
        self.obs, self.starts = state["obs"], state["starts"]
        self.state, self.cost_state = state["state"], state["cost_state"]
        self.stats.costs.clear()
        self.stats.costs.extend(state["episode_costs"])
        torch.set_rng_state(state["torch_rng"])
        self.history = list(state["history"])
        self.bc_history = list(state.get("bc_history", []))

    def save(self) -> Path:
        """Write ``checkpoint.pt`` (resumable), ``policy.pt`` (weights to evaluate) and ``history.jsonl``."""
        path = self.out / "checkpoint.pt"
        with atomic_output(path) as tmp:
            torch.save(self.state_dict(), tmp)
        export_policy(self.policy, self.config, self.out / "policy.pt", self.global_step, self.elapsed)
        write_atomic(self.out / "history.jsonl", "".join(json.dumps(_finite(r)) + "\n" for r in self.history))
        return path

    @classmethod
    def resume(
        cls,
        out_dir: str | Path,
        predictor=None,
        log: Callable[[str], None] = print,
        threads: int | None = None,
        changes: dict | None = None,
    ) -> Trainer:
        """The run saved in ``out_dir``, continuing where its checkpoint left off (``threads``: run with
        another torch thread count; the numbers then match the uninterrupted run only to rounding;
        ``changes``: new values of :data:`rl.config.RESUME_SETTINGS`, a larger ``total_steps`` to train a
        finished run further, ``anneal_lr`` and ``anneal_from_step`` to fine-tune it, ``lambda_lr`` to move λ
        faster or slower from here on)."""
        path = Path(out_dir) / "checkpoint.pt"
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint to resume at {str(path)!r}")
        state = load_train_file(path, keys=("policy",))
        config = config_from_dict(state["config"])
        if threads is not None:
            config = dataclasses.replace(config, torch_threads=threads)
        if changes:
            config = dataclasses.replace(config, **changes)
        trainer = cls(config, out_dir, predictor=predictor, log=log, start_weights=False)
        trainer.load_state_dict(state)
        return trainer


def load_start_weights(policy: CrowdNavNet, source: str) -> None:
    """Copy into ``policy`` the weights of ``source`` (:attr:`TrainConfig.init_from`): a shipped method's
    name or a policy / checkpoint file. Raises :class:`TrainFileError` naming what does not fit."""
    from .policy import LoadedPolicy, policy_file

    try:
        path = policy_file(source)
        start = LoadedPolicy.load(path)
    except FileNotFoundError as err:
        raise TrainFileError(f"init_from: {err} (give a shipped method's name or a .pt file)") from None
    mine, theirs = dataclasses.asdict(policy.config), dataclasses.asdict(start.net.config)
    differing = [key for key in mine if mine[key] != theirs.get(key)]
    if differing:
        key = differing[0]
        raise TrainFileError(
            f"init_from {str(path)!r}: its network has {key} = {theirs.get(key)!r}, this run's {mine[key]!r}"
        )
    try:
        policy.load_state_dict(start.net.state_dict())
    except RuntimeError as err:  # the same widths, other inputs: radii in the tokens or not, another horizon
        first = str(err).split("\n")[1].strip() if "\n" in str(err) else str(err)
        raise TrainFileError(f"init_from {str(path)!r} does not fit this run's observation: {first}") from None


def _finite(row: dict) -> dict:
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in row.items()}


# ---------------------------------------------------------------------------------------------- policies
class TrainFileError(ValueError):
    """A policy.pt or checkpoint.pt that cannot be read, or that train did not write."""


_UNREADABLE = (OSError, RuntimeError, EOFError, pickle.UnpicklingError, AttributeError, ImportError, ValueError)
"""What torch.load raises for a damaged file (a truncated copy, a Git LFS pointer, a file of another kind)."""


def load_train_file(path: Path, keys: tuple[str, ...] = ("state_dict", "policy")) -> dict:
    """A file written by train (``export_policy``'s policy.pt or a training checkpoint.pt): its payload.

    Raises :class:`TrainFileError` naming the file when torch cannot read it or it holds none of ``keys``."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except _UNREADABLE as err:
        raise TrainFileError(f"{str(path)!r} is not a file written by train ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict) or not any(key in payload for key in keys):
        raise TrainFileError(f"{str(path)!r} is not a file written by train (no {' or '.join(keys)} in it)")
    return payload


def config_to_dict(config: TrainConfig) -> dict:
    return dataclasses.asdict(config)


def config_from_dict(data: dict) -> TrainConfig:
    """The inverse of :func:`config_to_dict` (tuples restored, nested configs rebuilt)."""
    from common.config import apply_overrides

    return apply_overrides(TrainConfig(), data)


def export_policy(policy: CrowdNavNet, config: TrainConfig, path: Path, steps: int, seconds: float) -> None:
    """The weights and what is needed to rebuild and run them: a small file ``rl.policy`` loads."""
    payload = {
        "state_dict": policy.state_dict(),
        "network": dataclasses.asdict(policy.config),
        "config": config_to_dict(config),
        "steps": int(steps),
        "seconds": float(seconds),
    }
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)


def policy_episodes(
    policy: CrowdNavNet, env_config: EnvConfig, episodes: int, seed: int, predictor=None, num_envs: int = 32
) -> list[tuple[int, float]]:
    """(outcome, episode cost) of ``episodes`` episodes of the deterministic policy (action = mean), in the
    order they finish; the same episodes for a seed whatever the policy (episode k of slot b is fixed)."""
    env = SafeCrowdVectorEnv(env_config, min(num_envs, episodes), predictor=predictor)
    obs, _ = env.reset(seed=seed)
    B = env.num_envs
    state = policy.initial_state(B)
    starts = torch.ones(B, dtype=torch.bool)
    results: list[tuple[int, float]] = []
    started = np.zeros(B, dtype=np.int64) + 1
    counted = np.ones(B, dtype=bool)
    while len(results) < episodes:
        humans, mask, robot = observation_tensors(obs)
        with torch.no_grad():
            mean, _, state = policy(humans[None], mask[None], robot[None], state, starts[None])
        obs, _, terminated, truncated, info = env.step(mean[0].numpy())
        done = terminated | truncated
        for b in np.flatnonzero(done & counted):
            results.append((int(info["episode"]["outcome"][b]), float(info["episode"]["cost"][b])))
        # each slot runs episodes until the total is reached; slots started beyond it are not counted
        started += done
        counted = started <= (episodes - np.arange(B) + B - 1) // B
        starts = torch.from_numpy(done)
    return results[:episodes]


def evaluate_policy(
    policy: CrowdNavNet, env_config: EnvConfig, episodes: int, seed: int, predictor=None, num_envs: int = 32
) -> dict[str, float]:
    """SR, CR, TR and mean episode cost of the deterministic policy (action = mean) over ``episodes``."""
    results = policy_episodes(policy, env_config, episodes, seed, predictor, num_envs)
    outcomes = np.array([r[0] for r in results])
    return {
        "eval_success_rate": float(np.mean(outcomes == SUCCESS)),
        "eval_collision_rate": float(np.mean(outcomes == COLLISION)),
        "eval_timeout_rate": float(np.mean(outcomes == TIMEOUT)),
        "eval_cost": float(np.mean([r[1] for r in results])),
    }
