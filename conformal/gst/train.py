"""``gst-train``: train GST on windows from ``gst-data``; checkpoints every epoch, resumes, exports.

    gst-data --scenario default --episodes 600 --seed 1000 --out data/gst/train.npz
    gst-data --scenario default --episodes 100 --seed 2000 --out data/gst/val.npz
    gst-train --train data/gst/train.npz --val data/gst/val.npz --run runs/gst \
        --export conformal/gst/weights/gst_default.pt

The mean is trained on the displacement error of the predicted positions (the ADE the predictor is
judged by); the spread and correlation are trained on the Gaussian negative log-likelihood of every
observed future displacement, with the mean and the encoder held fixed in that term, so the
heteroscedastic weighting of the likelihood does not pull the mean towards the easy, straight-walking
cases. Validation reports ADE and FDE (m) of the predicted means against constant velocity on tracks
observed for at least two steps with a full future. The exported file holds the architecture and the
weights of the epoch with the best validation ADE. TensorBoard logs go to ``RUN/tb`` when tensorboard is installed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch

from common import atomic_output, version
from common.cli import field_help, plain

from .model import GSTConfig, GumbelSocialTransformer, gaussian_nll


@dataclass
class TrainConfig:
    """Training hyperparameters (each is a ``--flag``)."""

    train: str = "data/gst/train.npz"
    """Training windows (gst-data)."""
    val: str = "data/gst/val.npz"
    """Validation windows (gst-data, other seeds)."""
    run: str = "runs/gst"
    """Directory for checkpoints and logs; an existing checkpoint there is resumed."""
    export: str = ""
    """Where to write the best weights (empty: RUN/gst.pt)."""
    epochs: int = 30
    """Passes over the training windows."""
    batch_size: int = 64
    """Scenes per gradient step."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: float = 1e-4
    """Adam weight decay."""
    tau_start: float = 0.5
    """Gumbel-softmax temperature at the first epoch (edge heads only)."""
    tau_end: float = 0.1
    """Gumbel-softmax temperature at the last epoch."""
    seed: int = 0
    """Seed of the initial weights and the batch order."""
    threads: int = 0
    """torch threads (0: torch's default)."""
    edge_heads: int = 0
    """GST edge-selection heads (see GSTConfig)."""


def load_windows(path: str) -> dict[str, torch.Tensor]:
    with np.load(path) as data:
        return {
            k: torch.from_numpy(np.ascontiguousarray(data[k])) for k in ("obs_pos", "obs_valid", "fut_pos", "fut_valid")
        }


def data_meta(path: str) -> dict:
    """The ``meta`` record gst-data stores with its windows (scenario, seeds, episodes)."""
    with np.load(path) as data:
        return json.loads(str(data["meta"])) if "meta" in data.files else {}


def loss_terms(model: GumbelSocialTransformer, batch: dict[str, torch.Tensor], tau: float):
    """(position error in units of the displacement scale, NLL of the spread with the mean held fixed,
    predicted positions), averaged over the observed future steps."""
    obs_pos, obs_valid, fut_pos, fut_valid = batch["obs_pos"], batch["obs_valid"], batch["fut_pos"], batch["fut_valid"]
    mean, log_std, corr, positions = model(obs_pos, obs_valid, tau)
    scale = model.cfg.displacement_scale
    seen = fut_valid & obs_valid[:, :, -1:]
    position_error = (torch.linalg.norm(positions - fut_pos, dim=-1) * seen).sum() / seen.sum().clamp(min=1) / scale
    previous = torch.cat([obs_pos[:, :, -1:], fut_pos[:, :, :-1]], dim=2)
    target = (fut_pos - previous) / scale
    # a displacement counts when the track is seen at both ends of it
    prev_valid = torch.cat([obs_valid[:, :, -1:], fut_valid[:, :, :-1]], dim=2)
    valid = fut_valid & prev_valid
    nll = gaussian_nll(mean.detach(), log_std, corr, target)
    return position_error, (nll * valid).sum() / valid.sum().clamp(min=1), positions


def displacement_errors(pred: torch.Tensor, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-track ADE and FDE (m) on tracks with >= 2 observed steps and a full observed future."""
    eligible = (batch["obs_valid"][..., -2:].all(-1)) & batch["fut_valid"].all(-1)
    err = torch.linalg.norm(pred - batch["fut_pos"], dim=-1)  # (S, N, K)
    return err.mean(-1)[eligible], err[..., -1][eligible]


def constant_velocity(batch: dict[str, torch.Tensor], pred_len: int) -> torch.Tensor:
    step = batch["obs_pos"][:, :, -1] - batch["obs_pos"][:, :, -2]
    k = torch.arange(1, pred_len + 1, dtype=step.dtype)[None, None, :, None]
    return batch["obs_pos"][:, :, -1:, :] + k * step[:, :, None, :]


def evaluate(model: GumbelSocialTransformer, data: dict[str, torch.Tensor], batch_size: int = 256) -> dict:
    model.eval()
    ade, fde, cv_ade, cv_fde, nll, batches = [], [], [], [], 0.0, 0
    with torch.no_grad():
        for start in range(0, len(data["obs_pos"]), batch_size):
            batch = {k: v[start : start + batch_size] for k, v in data.items()}
            _, loss, pred = loss_terms(model, batch, tau=0.1)
            nll += float(loss)
            batches += 1
            a, f = displacement_errors(pred, batch)
            ca, cf = displacement_errors(constant_velocity(batch, model.cfg.pred_len), batch)
            ade.append(a), fde.append(f), cv_ade.append(ca), cv_fde.append(cf)
    cat = lambda xs: float(torch.cat(xs).mean())  # noqa: E731
    return {
        "nll": nll / max(batches, 1),
        "ade": cat(ade),
        "fde": cat(fde),
        "cv_ade": cat(cv_ade),
        "cv_fde": cat(cv_fde),
        "tracks": int(sum(len(a) for a in ade)),
    }


def save_atomic(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:
        torch.save(obj, tmp)


def train(cfg: TrainConfig) -> dict:
    from rich.progress import Progress

    torch.manual_seed(cfg.seed)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    run = Path(cfg.run)
    run.mkdir(parents=True, exist_ok=True)
    train_data, val_data = load_windows(cfg.train), load_windows(cfg.val)
    meta = data_meta(cfg.train)
    dt = meta.get("scenario", {}).get("config", {}).get("dt", 0.25)
    model = GumbelSocialTransformer(GSTConfig(edge_heads=cfg.edge_heads))
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=cfg.epochs)
    start_epoch, best, history = 0, float("inf"), []
    checkpoint = run / "checkpoint.pt"
    if checkpoint.exists():
        state = torch.load(checkpoint, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        start_epoch, best, history = state["epoch"], state["best"], state["history"]
        torch.set_rng_state(state["rng"])
        print(f"resuming {checkpoint} after epoch {start_epoch}")
    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"))
    except ImportError:
        pass
    export = Path(cfg.export) if cfg.export else run / "gst.pt"
    n = len(train_data["obs_pos"])
    with Progress() as progress:
        task = progress.add_task("epochs", total=cfg.epochs, completed=start_epoch)
        for epoch in range(start_epoch, cfg.epochs):
            tau = cfg.tau_start * (cfg.tau_end / cfg.tau_start) ** (epoch / max(cfg.epochs - 1, 1))
            model.train()
            order = torch.randperm(n)
            total, total_error, batches, started = 0.0, 0.0, 0, time.time()
            for start in range(0, n, cfg.batch_size):
                idx = order[start : start + cfg.batch_size]
                batch = {k: v[idx] for k, v in train_data.items()}
                position_error, nll, _ = loss_terms(model, batch, tau)
                loss = position_error + nll
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                optimizer.step()
                total += float(nll.detach())
                total_error += float(position_error.detach()) * model.cfg.displacement_scale
                batches += 1
            schedule.step()
            metrics = {
                "epoch": epoch + 1,
                "train_nll": total / batches,
                "train_ade": total_error / batches,
                "seconds": time.time() - started,
                **{f"val_{k}": v for k, v in evaluate(model, val_data).items()},
            }
            history.append(metrics)
            if writer is not None:
                for key, value in metrics.items():
                    if key != "epoch":
                        writer.add_scalar(key, value, epoch + 1)
            if metrics["val_ade"] < best:
                best = metrics["val_ade"]
                save_atomic(
                    {
                        "config": model.cfg.to_dict(),
                        "state_dict": model.state_dict(),
                        "dt": dt,
                        "metrics": metrics,
                        "train_config": asdict(cfg),
                        "data": {k: v for k, v in meta.items() if k != "scenario"}
                        | {"scenario": meta.get("scenario", {}).get("name")},
                    },
                    export,
                )
            save_atomic(
                {
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "schedule": schedule.state_dict(),
                    "epoch": epoch + 1,
                    "best": best,
                    "history": history,
                    "rng": torch.get_rng_state(),
                },
                checkpoint,
            )
            progress.console.print(
                f"epoch {epoch + 1:3d}  train ADE {metrics['train_ade']:.4f} nll {metrics['train_nll']:.3f}  "
                f"val nll {metrics['val_nll']:.3f}  "
                f"ADE {metrics['val_ade']:.4f} (CV {metrics['val_cv_ade']:.4f})  FDE {metrics['val_fde']:.4f} "
                f"(CV {metrics['val_cv_fde']:.4f})  {metrics['seconds']:.0f}s"
            )
            progress.advance(task)
    if writer is not None:
        writer.close()
    (run / "history.json").write_text(json.dumps(history, indent=1))
    return {"best_val_ade": best, "export": str(export), "history": history}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gst-train", description=plain(__doc__.split("\n\n")[0]))
    parser.add_argument("--version", action="version", version=version())
    for f in fields(TrainConfig):
        parser.add_argument(
            f"--{f.name.replace('_', '-')}",
            type=type(f.default),
            default=f.default,
            help=field_help(TrainConfig, f.name),
        )
    args = parser.parse_args(argv)
    cfg = TrainConfig(**vars(args))
    for path in (cfg.train, cfg.val):
        if not Path(path).is_file():
            print(f"gst-train: error: data file {path!r} does not exist (make it with gst-data)", file=sys.stderr)
            return 2
    result = train(cfg)
    print(f"best validation ADE {result['best_val_ade']:.4f} m; weights: {result['export']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
