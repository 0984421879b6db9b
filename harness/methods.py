"""The methods ``evaluate --method`` knows, each a factory of :class:`planners.Planner`.

Any method can be wrapped in the safety fallback by appending ``+fallback`` (``orca+fallback``).
Options (``--predictor``, ``--mpc-option KEY=VALUE``) reach every MPC, the fallback's included;
``--fallback-option KEY=VALUE`` sets the fallback's own (``options["fallback"]``); ``--policy-predictor``
replaces the predictor in every learned policy's observation (``options["policy_predictor"]``);
``--batch-policies`` runs each learned policy for a worker's whole batch at once, under ``+fallback`` too
(``options["batch_policies"]``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planners import BatchedPlanner, ORCAPlanner, Planner, SocialForcePlanner

FALLBACK_SUFFIX = "+fallback"


@dataclass(frozen=True)
class MethodSpec:
    name: str
    description: str
    factory: Callable[[dict], Planner]
    extras: tuple[str, ...] = ()
    """Package extras the method needs (checked before a run starts)."""
    batchable: bool = False
    """``factory(options, num_envs)`` gives one planner for a whole batch of environments (the learned
    methods, ``--batch-policies``)."""


def _mpc(backend: str, predictor: str, name: str, **defaults) -> Callable[[dict], Planner]:
    """Factory of a conformal MPC; ``defaults`` are MPCConfig fields that ``--mpc-option`` can still override."""

    def factory(options: dict) -> Planner:
        from planners.mpc import ConformalMPC

        from .predictors import make_dtaci_config, make_mpc_config, make_predictor

        chosen = options.get("predictor") or predictor
        config = make_mpc_config({**options, "mpc": {**defaults, **(options.get("mpc") or {})}})
        return ConformalMPC(
            backend=backend,
            predictor=make_predictor(chosen),
            config=config,
            dtaci=make_dtaci_config(options),
            name=name,
        )

    return factory


def _learned(method: str) -> Callable:
    """Factory of a shipped learned policy (``rl/policies/<method>``): ``factory(options)`` for one
    environment, ``factory(options, num_envs)`` for a batch."""

    def factory(options: dict, num_envs: int | None = None) -> Planner:
        from rl.policy import LoadedPolicy, shipped_policy

        return _policy_planner(_loaded(LoadedPolicy, shipped_policy(method)), method, options, num_envs)

    return factory


def _checkpoint(options: dict, num_envs: int | None = None) -> Planner:
    from rl.policy import LoadedPolicy

    path = options.get("checkpoint")
    if not path:
        raise ValueError("method rl needs --checkpoint PATH (a policy.pt or checkpoint.pt written by train)")
    return _policy_planner(_loaded(LoadedPolicy, path), "rl", options, num_envs)


def _policy_planner(policy, name: str, options: dict, num_envs: int | None) -> Planner:
    """A learned policy's planner for one environment (``num_envs`` None) or for a batch."""
    from rl.policy import BatchedRLPlanner, RLPlanner

    predictor = _policy_predictor(options)
    if num_envs is None:
        return RLPlanner(policy, name=name, predictor=predictor)
    return BatchedRLPlanner(policy, num_envs, name=name, predictor=predictor)


def _policy_predictor(options: dict):
    """The predictor ``--policy-predictor`` puts in a learned policy's observation (None: its own)."""
    name = options.get("policy_predictor")
    if name is None:
        return None
    from .predictors import make_predictor

    return make_predictor(name)


_policies: dict = {}


def _loaded(loader, path):
    """Policies are read once per process and shared: a planner keeps its own state, the weights are fixed."""
    key = str(path)
    if key not in _policies:
        _policies[key] = loader.load(path)
    return _policies[key]


COST_LIMIT_SWEEP = ("0.8", "1.2")
"""Cost limits of the shipped sweep beside ``ours-cv``'s 0.4 (same seed, budget and everything else)."""

LEARNED = {
    "ours-cv": "the paper's method: PPO-Lagrangian policy with predictions and DtACI radii (CV predictor)",
    "ours-gst": "the paper's method with the GST predictor",
    "rl-aci": "ablation: radii in the observation, no Lagrangian (plain PPO)",
    "rl-noaci": "ablation: neither radii nor Lagrangian",
    "crowdnavpp": "CrowdNav++: predictions without radii, its prediction-intrusion reward (plain PPO)",
    **{
        f"ours-cv-limit{limit}": f"the cost-limit sweep: ours-cv trained with cost limit {limit} (ours-cv has 0.4)"
        for limit in COST_LIMIT_SWEEP
    },
    "ours-cv-visible": "ours-cv trained with the robot visible to humans (the visible-robot cross-evaluation)",
    "ours-cv-20m": "ours-cv trained on to the paper's budget, 20 M steps (every other learned method has 10 M)",
    "ours-gst-20m": "ours-gst trained on to the paper's budget, 20 M steps (every other learned method has 10 M)",
    "ours-gst-20m-anneal": "ours-gst-20m with its learning rates annealed to 0 over the last 2.4 M of its 20 M steps",
    "ours-cv-26m-anneal": "ours-cv trained on to 26 M steps, its learning rates annealed to 0 over the last 3.2 M",
    "ours-cv-20m-anneal": "ours-cv-20m with its learning rates annealed to 0 over the last 2.4 M of its 20 M steps",
    "ours-gst-26m-anneal": "ours-gst trained on to 26 M steps, its learning rates annealed to 0 over the last 3.2 M",
    "rl-noaci-20m-anneal": "rl-noaci trained on to 20 M steps, annealed as ours-cv-20m-anneal (the ablation's twin)",
    "rl-aci-20m-anneal": "rl-aci trained on to 20 M steps, annealed as ours-cv-20m-anneal (the ablation's twin)",
    "crowdnavpp-20m-anneal": "crowdnavpp trained on to 20 M steps, annealed as ours-cv-20m-anneal (the twin)",
    "ours-cv-stdadv": "ours-cv with the cost advantage standardised, as in the authors' code (ours-cv centres it)",
    "ours-cv-bc": "ours-cv warm-started from the MPC (24 DAgger rounds), annealed over its last 3.1 M of 10 M steps",
    "ours-gst-bc": "ours-gst warm-started and annealed as ours-cv-bc (24 DAgger rounds of the MPC, 10 M steps)",
    "ours-cv-anneal": "ours-cv annealed as ours-cv-bc (over its last 3.1 M of 10 M steps), no warm start",
    "ours-gst-bc-20m-anneal": "ours-gst-bc's warm start trained on to 20 M steps, annealed over the last 2.4 M",
    "ours-gst-bc-26m-anneal": "ours-gst-bc's warm start trained on to 26 M steps, annealed over the last 3.2 M",
    "ours-gst-bc-28m-anneal": "ours-gst-bc-26m-anneal trained 2 M steps on, its rates re-raised to 1/4 and annealed",
    "ours-gst-bc-30m-anneal": "ours-gst-bc-28m-anneal trained 2 M steps on, re-raised and annealed the same way",
    "ours-gst-bc-30m-swa": "the mean of the weights of ours-gst-bc-26m-anneal, -28m-anneal and -30m-anneal (SWA)",
    "ours-cv-bc-wide": "ours-cv-bc with the wide network (the CPU preset twice as wide in every layer, 10 M steps)",
    "ours-gst-bc-wide": "ours-gst-bc with the wide network (the GST counterpart of ours-cv-bc-wide, 10 M steps)",
    "ours-cv-bc-wide-fixedstd": "ours-cv-bc-wide with the action std held at e^-1 (10 M steps, 3.9 h)",
}


ANNEAL_20M = ["total_steps=20000000", "anneal_lr=true", "anneal_from_step=17633280"]
"""The 20 M recipe: the constant rate to 17,633,280 steps (where ``ours-gst-20m-anneal`` forked), then the decay."""
ANNEAL_26M = ["total_steps=26000000", "anneal_lr=true", "anneal_from_step=22824960"]
"""The 26 M recipe: the constant rate to 22,824,960 steps (where ``ours-cv-26m-anneal`` forked), then the decay."""

ANNEAL_10M = ["total_steps=10000000", "anneal_lr=true", "anneal_from_step=6900480"]
"""The 10 M recipe: the constant rate to 6,900,480 steps (where ``ours-cv-bc`` was resumed), then the decay."""

ANNEAL_FROM_20M = ["anneal_lr=true", "anneal_from_step=20000000"]
"""A finished run's rates re-raised by a resume: the decay as if begun at 20 M steps (a quarter of the constant
rate at 26 M, 0 at 28 M)."""

ANNEAL_FROM_22M = ["anneal_lr=true", "anneal_from_step=22000000"]
"""The same 2 M steps later: a quarter of the constant rate at 28 M, 0 at 30 M."""

BC_WARM_START = ["bc.rounds=24", "critic_warmup=10", "log_std_init=-1.0"]
"""The DAgger warm start of ``ours-cv-bc``: 24 rounds of cloning the MPC, then 10 critic-only iterations, the
actor's standard deviation starting at e^-1 (the clone's actions, not a unit-noise walk)."""

ANNEALED = {
    "ours-gst-20m-anneal": ("ours-gst", ANNEAL_20M),
    "ours-cv-26m-anneal": ("ours-cv", ANNEAL_26M),
    "ours-cv-20m-anneal": ("ours-cv", ANNEAL_20M),
    "ours-gst-26m-anneal": ("ours-gst", ANNEAL_26M),
    "rl-noaci-20m-anneal": ("rl-noaci", ANNEAL_20M),
    "rl-aci-20m-anneal": ("rl-aci", ANNEAL_20M),
    "crowdnavpp-20m-anneal": ("crowdnavpp", ANNEAL_20M),
    "ours-cv-anneal": ("ours-cv", ANNEAL_10M),
    "ours-cv-bc": ("ours-cv", [*BC_WARM_START, *ANNEAL_10M]),
    "ours-gst-bc": ("ours-gst", [*BC_WARM_START, *ANNEAL_10M]),
    "ours-gst-bc-20m-anneal": ("ours-gst", [*BC_WARM_START, *ANNEAL_20M]),
    "ours-gst-bc-26m-anneal": ("ours-gst", [*BC_WARM_START, *ANNEAL_26M]),
    "ours-cv-bc-wide": ("ours-cv", ["network=wide", *BC_WARM_START, *ANNEAL_10M]),
    "ours-gst-bc-wide": ("ours-gst", ["network=wide", *BC_WARM_START, *ANNEAL_10M]),
    "ours-cv-bc-wide-fixedstd": ("ours-cv", ["network=wide", "learn_std=false", *BC_WARM_START, *ANNEAL_10M]),
}
"""Preset and settings of the annealed runs: a constant learning rate to ``anneal_from_step`` (where each was
forked from its constant-rate run; ``ours-cv-anneal`` and the ``-bc-wide`` runs were trained on this schedule
from their start), then a linear decay to 0 at ``total_steps``; the ``-bc`` runs begin with the warm start
:data:`BC_WARM_START`."""


FINE_TUNED = {
    "ours-gst-bc-28m-anneal": ("ours-gst-bc-26m-anneal", ["total_steps=28000000", *ANNEAL_FROM_20M]),
    "ours-gst-bc-30m-anneal": ("ours-gst-bc-28m-anneal", ["total_steps=30000000", *ANNEAL_FROM_22M]),
}
"""Policies trained on from another's finished run: (that run, the ``--set`` of the resume of its copy)."""

AVERAGED = {"ours-gst-bc-30m-swa": ("ours-gst-bc-26m-anneal", "ours-gst-bc-28m-anneal", "ours-gst-bc-30m-anneal")}
"""Policies whose weights are the mean of other policies' (``python -m rl.average``): the members, in the order
they were trained. Each member ends one learning-rate cycle of the same run, as in stochastic weight averaging."""


def train_command(method: str) -> str:
    """The ``train`` command that makes the shipped policy of a learned method (10 M steps, as shipped,
    unless the name says otherwise); for one of :data:`FINE_TUNED`, its parent's, then the resume of a copy;
    for one of :data:`AVERAGED`, its last member's (whose chain makes the others), then the averaging."""
    base = method.removesuffix(FALLBACK_SUFFIX)
    if base in AVERAGED:
        members = AVERAGED[base]
        runs = " ".join(f"runs/train/{member}" for member in members)
        return f"{train_command(members[-1])}, then python -m rl.average {base} {runs} --dest runs/train"
    if base in FINE_TUNED:
        parent, sets = FINE_TUNED[base]
        return (
            f"{train_command(parent)}, then cp -r runs/train/{parent} runs/train/{base} and "
            f"train --resume runs/train/{base} --set {' '.join(sets)}"
        )
    preset, sets = base, ["total_steps=10000000"]
    if base.startswith("ours-cv-limit"):
        preset, sets = "ours-cv", [f"cost_limit={base.removeprefix('ours-cv-limit')}", *sets]
    elif base == "ours-cv-visible":
        preset, sets = "ours-cv", ["env.scenario=default+visible", *sets]
    elif base in ("ours-cv-20m", "ours-gst-20m"):
        preset, sets = base.removesuffix("-20m"), ["total_steps=20000000"]
    elif base in ANNEALED:
        preset, sets = ANNEALED[base]
    elif base == "ours-cv-stdadv":
        preset, sets = "ours-cv", ["cost_advantage=standardise", *sets]
    return f"train --method {preset} --set {' '.join(sets)} --out runs/train/{base}"


MPC_COST = {
    "w_slack_l1": 0.0,
    "w_slack_l2": 10.0,
    "slack_decay": 1.0,
    "personal_space": 0.0,
    "standing_personal_space": 0.0,
    "route": False,
    "evasion": False,
}
"""``mpc-cost``: intrusion into a conformal disk is priced 10 per square metre at every step, as a cost
term the tracking can outweigh, instead of the near-hard constraint of ``mpc``; none of ``mpc``'s additions
(personal space, route, evasion check)."""

MPC_DEFAULTS: dict[str, dict] = {"mpc-fatrop": {"nlp_solver": "fatrop"}, "mpc-cost": MPC_COST}
"""The MPCConfig fields a method sets for itself (``--mpc-option`` still overrides them)."""

METHODS: dict[str, MethodSpec] = {
    spec.name: spec
    for spec in (
        MethodSpec(
            "orca", "ORCA robot planner on the observed humans (CrowdNav baseline)", lambda options: ORCAPlanner()
        ),
        MethodSpec(
            "sf",
            "social-force robot planner on the observed humans (CrowdNav baseline)",
            lambda options: SocialForcePlanner(),
        ),
        MethodSpec(
            "orca-paper",
            "ORCA as the authors' baseline runs it: observed humans plus their TRUE positions "
            "1-5 steps ahead (a roll-out of the simulator: privileged) as extra agents",
            lambda options: ORCAPlanner(future="truth", future_steps=5, name="orca-paper"),
        ),
        MethodSpec(
            "sf-paper",
            "social force as the authors' baseline runs it: observed humans plus their TRUE "
            "positions 1-5 steps ahead (privileged) as extra agents",
            lambda options: SocialForcePlanner(future="truth", future_steps=5, name="sf-paper"),
        ),
        MethodSpec(
            "orca-cv5",
            "ORCA on observed humans plus their constant-velocity positions 1-5 steps ahead "
            "(the authors' input made realisable)",
            lambda options: ORCAPlanner(future="cv", future_steps=5, name="orca-cv5"),
        ),
        MethodSpec(
            "sf-cv5",
            "social force on observed humans plus their constant-velocity positions 1-5 steps ahead",
            lambda options: SocialForcePlanner(future="cv", future_steps=5, name="sf-cv5"),
        ),
        MethodSpec(
            "mpc",
            "conformal MPC, OSQP back end (linearised disks, SQP), constant-velocity predictor",
            _mpc("osqp", "cv", "mpc"),
            ("mpc",),
        ),
        MethodSpec(
            "mpc-casadi",
            "conformal MPC, CasADi/IPOPT back end (exact disks), constant-velocity predictor",
            _mpc("casadi", "cv", "mpc-casadi"),
            ("mpc",),
        ),
        MethodSpec(
            "mpc-fatrop",
            "conformal MPC, CasADi back end solved by fatrop (staged form, exact disks), constant-velocity predictor",
            _mpc("casadi", "cv", "mpc-fatrop", **MPC_DEFAULTS["mpc-fatrop"]),
            ("mpc",),
        ),
        MethodSpec(
            "mpc-gst",
            "conformal MPC, OSQP back end, GST predictor (shipped weights)",
            _mpc("osqp", "gst", "mpc-gst"),
            ("mpc", "rl"),
        ),
        MethodSpec(
            "mpc-cost",
            "an MPC of the paper's kind: the DtACI disks only as a penalty in the cost (no disk "
            "constraints, no personal space, no route), OSQP, constant-velocity predictor",
            _mpc("osqp", "cv", "mpc-cost", **MPC_DEFAULTS["mpc-cost"]),
            ("mpc",),
        ),
        *(
            MethodSpec(name, text + " (shipped weights)", _learned(name), ("rl",), batchable=True)
            for name, text in LEARNED.items()
        ),
        MethodSpec(
            "rl",
            "any learned policy: --checkpoint PATH (policy.pt or checkpoint.pt from train)",
            _checkpoint,
            ("rl",),
            batchable=True,
        ),
    )
}


class UnknownMethodError(ValueError):
    pass


def check_method(name: str) -> None:
    base = name[: -len(FALLBACK_SUFFIX)] if name.endswith(FALLBACK_SUFFIX) else name
    if base not in METHODS:
        known = ", ".join(sorted(METHODS))
        raise UnknownMethodError(f"unknown method {name!r}; available: {known} (each also as NAME{FALLBACK_SUFFIX})")


def required_extras(name: str, options: dict | None = None) -> list[str]:
    """The extras method ``name`` needs with these options (a fallback needs the MPC's; GST needs torch)."""
    check_method(name)
    fallback = name.endswith(FALLBACK_SUFFIX)
    base = name[: -len(FALLBACK_SUFFIX)] if fallback else name
    extras = set(METHODS[base].extras) | ({"mpc"} if fallback else set())
    if (options or {}).get("predictor") == "gst" and (fallback or "mpc" in extras):
        extras.add("rl")
    return sorted(extras)


def make_planner(name: str, options: dict | None = None) -> Planner:
    """A fresh planner for method ``name`` (``NAME+fallback`` wraps NAME in the safety fallback)."""
    check_method(name)
    options = options or {}
    if name.endswith(FALLBACK_SUFFIX):
        return _fallback(make_planner(name[: -len(FALLBACK_SUFFIX)], options), name, options)
    return METHODS[name].factory(options)


def is_learned(name: str) -> bool:
    """Whether method ``name`` (or the policy under ``NAME+fallback``) is a learned policy."""
    base = name.removesuffix(FALLBACK_SUFFIX)
    return base in LEARNED or base == "rl"


LEARNED_FALLBACK = {"policy_guide": 1.0}
"""The fallback's settings under a learned policy (``ours-cv+fallback``, ``rl+fallback``, ...), over
:class:`~planners.fallback.SafetyFallback`'s defaults: its MPC, taking over from an unsafe action, plans
along the policy's action held (since December 21, 2026: fewer collisions under every learned policy
measured; under ORCA more, so other planners keep the route to the goal: docs/mpc.md, "The MPC guided by
the policy")."""


def fallback_settings(name: str, given: dict | None = None) -> dict:
    """Every setting of the safety fallback of method ``name`` (``NAME+fallback``): ``given``
    (``--fallback-option``) over the method's own defaults (:data:`LEARNED_FALLBACK` for a learned policy)
    over :class:`~planners.fallback.SafetyFallback`'s."""
    from planners.fallback import resolved_fallback_settings

    own = LEARNED_FALLBACK if is_learned(name) else {}
    return resolved_fallback_settings({**own, **(given or {})})


def _fallback(policy: Planner, name: str, options: dict) -> Planner:
    """``policy`` under the safety fallback of method ``name`` (``NAME+fallback``), with its own MPC."""
    from planners.fallback import SafetyFallback
    from planners.mpc import ConformalMPC

    from .predictors import make_dtaci_config, make_mpc_config, make_predictor

    mpc = ConformalMPC(
        predictor=make_predictor(options.get("predictor") or "cv"),
        config=make_mpc_config(options),
        dtaci=make_dtaci_config(options),
    )
    return SafetyFallback(policy=policy, mpc=mpc, name=name, **fallback_settings(name, options.get("fallback")))


def make_planners(name: str, num_envs: int, options: dict | None = None) -> tuple[list[Planner], bool]:
    """The planners of ``num_envs`` environments: ``([planner], True)`` for a planner that acts for the
    whole batch at once (no per-episode state, or a learned policy, alone or under the fallback, with
    ``--batch-policies``: ``options["batch_policies"]``), else one planner per environment and ``False``."""
    check_method(name)
    options = options or {}
    fallback = name.endswith(FALLBACK_SUFFIX)
    spec = METHODS[name.removesuffix(FALLBACK_SUFFIX)]
    if options.get("batch_policies") and spec.batchable:
        policy = spec.factory(options, num_envs)
        if not fallback:
            return [policy], True
        from planners.fallback import BatchedSafetyFallback

        return [BatchedSafetyFallback(policy, num_envs, lambda p: _fallback(p, name, options), name)], True
    first = make_planner(name, options)
    if isinstance(first, BatchedPlanner):
        return [first], True
    return [first] + [make_planner(name, options) for _ in range(num_envs - 1)], False


def show_truth(planners: list, world, active=None) -> None:
    """Show each per-environment planner (``planners[b]`` acts in environment b) that plans on the crowd's
    true future (an MPC with ``--predictor truth``, or an authors' baseline under the fallback) its
    environment's next steps, from one roll-out of ``world`` for the batch; nothing when none does. Only
    the ``active`` environments (None: all) are shown."""
    from sim.world import HumanFutures

    takers = [b for b, p in enumerate(planners) if getattr(p, "privileged", False) and (active is None or active[b])]
    if not takers:
        return
    if world is None:
        raise ValueError(f"{planners[takers[0]].name} plans on the crowd's true future: pass world")
    futures = world.human_futures(max(planners[b].future_steps for b in takers))
    for b in takers:
        one = slice(b, b + 1)
        planners[b].show_future(HumanFutures(pos=futures.pos[one], vel=futures.vel[one], id=futures.id[one]))


def act_all(planners: list[Planner], batched: bool, observation, world=None, active=None) -> np.ndarray:
    """(B, 2) commands of :func:`make_planners`' planners for a batched observation. A privileged planner
    (the authors' baselines) is also shown ``world``'s true future; a planner with a state per environment
    (``reset_envs``: a batched learned policy) acts only for the ``active`` ones (None: all)."""
    if batched:
        planner = planners[0]
        if hasattr(planner, "reset_envs"):
            show_truth(getattr(planner, "fallbacks", []), world, active)
            return np.asarray(planner.act_batch(observation, active), dtype=np.float64)
        if getattr(planner, "privileged", False):
            if world is None:
                raise ValueError(f"{planner.name} needs the world's future: pass world")
            return np.asarray(
                planner.act_batch(observation, world.human_futures(planner.future_steps)), dtype=np.float64
            )
        return np.asarray(planner.act_batch(observation), dtype=np.float64)
    show_truth(planners, world)
    return np.stack([p.act(observation[b]) for b, p in enumerate(planners)])
