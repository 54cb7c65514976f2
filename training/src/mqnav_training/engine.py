"""Training loop, prediction, metrics and the Optuna search."""

from __future__ import annotations

import math
import os
import random
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from .models import build

THREADS = int(os.environ.get("MQNAV_TORCH_THREADS", "2"))
torch.set_num_threads(THREADS)


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# ----------------------------------------------------------------------------------------------
# targets, losses, metrics
# ----------------------------------------------------------------------------------------------


def targets_for(name: str, labels: np.ndarray) -> np.ndarray:
    """compact: (dx_h, dy_h, dz_h); paper models: (d, dh)."""
    return (labels[:, 2:5] if name == "compact" else labels[:, 0:2]).astype(np.float32)


def derived(name: str, out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d_hat, dh_hat) from raw network outputs."""
    out = np.asarray(out, dtype=np.float64)
    if name == "compact":
        return np.hypot(out[:, 0], out[:, 1]), -out[:, 2]
    return out[:, 0], out[:, 1]


def beta_nll(out: torch.Tensor, y: torch.Tensor, beta: float = 0.5) -> torch.Tensor:
    """Gaussian NLL per axis, 0.5 * (logvar + (y - mu)^2 / var), averaged.

    With ``beta > 0`` each term is weighted by stop-grad(var)^beta (beta-NLL, Seitzer et al. 2022),
    which keeps the optimum (var = residual variance) but stops high-variance windows from being
    ignored by the mean; beta = 0 is the plain Gaussian NLL (== torch.nn.GaussianNLLLoss, full=False)."""
    mu, logvar = out[:, :3], out[:, 3:]
    var = torch.exp(logvar)
    nll = 0.5 * (logvar + (y - mu) ** 2 / var)
    if beta > 0:
        nll = nll * var.detach() ** beta
    return nll.mean()


def metrics(name: str, out: np.ndarray, labels: np.ndarray) -> dict:
    d_hat, dh_hat = derived(name, out)
    err = labels[:, 0] - d_hat
    res = {
        "drmse_m": float(np.sqrt(np.mean(err**2))),
        "dmax_m": float(np.max(np.abs(err))),
        "dh_rmse_m": float(np.sqrt(np.mean((labels[:, 1] - dh_hat) ** 2))),
        "windows": int(len(labels)),
    }
    if name == "compact":
        mu = np.asarray(out[:, :3], dtype=np.float64)
        sd = np.exp(0.5 * np.asarray(out[:, 3:], dtype=np.float64))
        z = (labels[:, 2:5] - mu) / sd
        res["vec_rmse_m"] = [float(v) for v in np.sqrt(np.mean((labels[:, 2:5] - mu) ** 2, axis=0))]
        res["z_rms"] = [float(v) for v in np.sqrt(np.mean(z**2, axis=0))]
        res["within_2sigma"] = [float(v) for v in np.mean(np.abs(z) < 2.0, axis=0)]
    return res


def trivial_metrics(train_labels: np.ndarray, labels: np.ndarray) -> dict:
    d_mean, dh_mean = float(train_labels[:, 0].mean()), float(train_labels[:, 1].mean())
    err = labels[:, 0] - d_mean
    return {
        "d_mean_m": d_mean,
        "drmse_m": float(np.sqrt(np.mean(err**2))),
        "dmax_m": float(np.max(np.abs(err))),
        "dh_rmse_m": float(np.sqrt(np.mean((labels[:, 1] - dh_mean) ** 2))),
        "windows": int(len(labels)),
    }


# ----------------------------------------------------------------------------------------------
# training
# ----------------------------------------------------------------------------------------------


@dataclass
class TrainConfig:
    name: str
    lr: float = 1e-3
    dropout: float = 0.1
    epochs: int = 70
    batch: int = 64
    seed: int = 0
    warmup_epochs: int = 3  # compact: MSE warm-up before the NLL
    beta: float = 0.5  # compact: beta-NLL exponent
    augment: bool = True  # compact: noise / bias / scale jitter on the normalised input
    weight_decay: float = 0.0
    max_batches: int | None = None  # cap batches per epoch (reduced recipe)
    progress: bool = True
    desc: str = ""
    extra: dict = field(default_factory=dict)


def _augment(xb: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    b = xb.shape[0]
    noise = 0.03 * torch.randn(xb.shape, generator=g)
    bias = 0.05 * torch.randn((b, 6, 1), generator=g)
    scale = 1.0 + 0.02 * torch.randn((b, 6, 1), generator=g)
    return xb * scale + bias + noise


def predict(model: nn.Module, x: np.ndarray | torch.Tensor, batch: int = 256) -> np.ndarray:
    model.eval()
    x = torch.as_tensor(x)
    outs = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            outs.append(model(x[i : i + batch]).float().numpy())
    return np.concatenate(outs, axis=0) if outs else np.zeros((0, 1), np.float32)


def train(cfg: TrainConfig, x: np.ndarray, y: np.ndarray, epoch_callback=None) -> tuple[nn.Module, dict]:
    """Adam + ReduceLROnPlateau(factor 0.7, patience 4) on the epoch's training loss, batch 64.

    ``epoch_callback(epoch, model) -> bool`` may stop training (Optuna pruning) by returning False."""
    set_seed(cfg.seed)
    kw = {"dropout": cfg.dropout}
    model = build(cfg.name, **kw)
    with torch.no_grad():  # start the output at the training mean (and variance) of the targets
        last = model.head[-1]
        ym = torch.as_tensor(y).mean(0)
        last.bias[: ym.numel()] = ym
        if cfg.name == "compact":
            last.bias[3:] = torch.log(torch.as_tensor(y).var(0).clamp_min(1e-6))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="min", factor=0.7, patience=4)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    n = len(xt)
    g = torch.Generator().manual_seed(cfg.seed)
    hist = {"loss": [], "lr": [], "epoch_s": []}
    compact = cfg.name == "compact"
    bar = tqdm(range(cfg.epochs), desc=cfg.desc or cfg.name, disable=not cfg.progress, mininterval=2.0,
               dynamic_ncols=True)
    for epoch in bar:
        t0 = time.perf_counter()
        model.train()
        perm = torch.randperm(n, generator=g)
        nb = math.ceil(n / cfg.batch)
        if cfg.max_batches:
            nb = min(nb, cfg.max_batches)
        tot = 0.0
        for b in range(nb):
            idx = perm[b * cfg.batch : (b + 1) * cfg.batch]
            if len(idx) < 2:
                continue  # BatchNorm needs > 1 sample
            xb, yb = xt[idx], yt[idx]
            if compact and cfg.augment:
                xb = _augment(xb, g)
            out = model(xb)
            if compact:
                if epoch < cfg.warmup_epochs:
                    loss = nn.functional.mse_loss(out[:, :3], yb)
                else:
                    loss = beta_nll(out, yb, cfg.beta)
            else:
                loss = nn.functional.mse_loss(out, yb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach())
        mean_loss = tot / max(nb, 1)
        # the plateau scheduler follows the training loss (no validation data enters training);
        # the warm-up -> NLL switch changes the loss scale, so restart its memory there
        if compact and epoch == cfg.warmup_epochs:
            sched.best = float("inf")
            sched.num_bad_epochs = 0
        sched.step(mean_loss)
        hist["loss"].append(mean_loss)
        hist["lr"].append(opt.param_groups[0]["lr"])
        hist["epoch_s"].append(time.perf_counter() - t0)
        bar.set_postfix(loss=f"{mean_loss:.4f}", lr=f"{opt.param_groups[0]['lr']:.2e}")
        if epoch_callback is not None and not epoch_callback(epoch, model):
            hist["stopped_at"] = epoch + 1
            break
    bar.close()
    model.eval()
    hist["epochs_run"] = len(hist["loss"])
    return model, hist


# ----------------------------------------------------------------------------------------------
# Optuna search over learning rate and last-layer dropout
# ----------------------------------------------------------------------------------------------

LR_RANGE = {"compact": (3e-4, 1e-2), "mqn": (1e-5, 1e-3), "quadnet": (1e-5, 1e-3)}


def optuna_search(base: TrainConfig, trials: int, x_fit, y_fit, x_eval, labels_eval, seed: int = 0,
                  prune: bool = True) -> dict:
    """TPE search of (lr, dropout) minimising DRMSE on an evaluation split. Returns a summary."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    lo, hi = LR_RANGE[base.name]
    t0 = time.perf_counter()

    def objective(trial):
        lr = trial.suggest_float("lr", lo, hi, log=True)
        dropout = trial.suggest_float("dropout", 0.0, 0.5)
        cfg = TrainConfig(**{**base.__dict__, "lr": lr, "dropout": dropout,
                             "desc": f"{base.name} trial {trial.number}", "progress": base.progress})

        def cb(epoch, model):
            if not prune or epoch < 2 or (epoch + 1) % 2:
                return True
            trial.report(metrics(base.name, predict(model, x_eval), labels_eval)["drmse_m"], epoch)
            return not trial.should_prune()

        model, hist = train(cfg, x_fit, y_fit, epoch_callback=cb)
        if "stopped_at" in hist:
            raise optuna.TrialPruned()
        return metrics(base.name, predict(model, x_eval), labels_eval)["drmse_m"]

    pruner = optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=4) if prune else optuna.pruners.NopPruner()
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed), pruner=pruner)
    # first trial at the base configuration, so a tiny search never does worse than the default
    study.enqueue_trial({"lr": min(max(base.lr, lo), hi), "dropout": base.dropout})
    study.optimize(objective, n_trials=trials)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    return {
        "best": dict(study.best_params) if done else {"lr": base.lr, "dropout": base.dropout},
        "best_value_drmse_m": float(study.best_value) if done else None,
        "trials": len(study.trials),
        "completed": len(done),
        "pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in study.trials),
        "wall_s": time.perf_counter() - t0,
        "history": [{"lr": t.params.get("lr"), "dropout": t.params.get("dropout"), "value": t.value,
                     "state": t.state.name} for t in study.trials],
    }
