"""Fit the compact network to a vehicle from its own windows (issue 12 item 2).

    python -m mqnav_training.fit --windows out/windows/mine-s60 --base models/quadrotor-compact.onnx \
        --val out/windows/mine-val-s120 --out models/mine-compact.onnx

``--windows``: windows from ``mqnav windows`` (``--labels smoothed`` for a vehicle without a
reference system). ``--base``: a shipped ``*-compact.onnx`` to fit (its weights are read
back from the ONNX, where the exporter folded each BatchNorm into its convolution: the BatchNorm
layers are restored as the identity plus that bias and kept frozen), or omit it to start from no
model. With a base, ``--method cv`` (default) is ``cvfit.py``'s leave-one-path-out choice among
the base itself, a scale + offset and the head shrunk toward the base, refused (the base kept,
its variance recalibrated) unless the flights' own held-out paths say it helps; ``--method
finetune`` is the plain fine-tuning of every layer (``--epochs``, ``--lr``). ``--val``: windows to score on (e.g. the held-out paths, any label source); without it, a
held-out 20 % of the flights. Too few windows: refused, with the count needed. The ONNX metadata
records the base model, the flights, the label source and the validation figures. Beside the model,
its out-of-distribution statistics over its fitting windows (``oodstats.py``: ``mqnav ood-stats``,
found as ``--mqnav`` or ``$MQNAV_BIN/mqnav``), so that mqnavd gates it as it gates the shipped model.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import cvfit, engine, oodstats
from .data import CITATIONS, Windows, compute_normalisation, label_frame, load_windows, normalise
from .engine import TrainConfig, beta_nll, metrics, predict, targets_for, trivial_metrics
from .export import sha256_file, write_model
from .models import Compact

MIN_WINDOWS = 200


def load_compact_from_onnx(path: str | Path) -> tuple[Compact, dict]:
    """A Compact with the weights of an exported model, and its metadata (normalisation)."""
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    meta = json.loads(path.with_suffix(".json").read_text())
    if meta.get("architecture") != "Compact":
        raise SystemExit(f"{path}: architecture {meta.get('architecture')!r}, only Compact can be fine-tuned")
    g = onnx.load(str(path)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    convs = [[inits[x] for x in n.input[1:] if x in inits] for n in g.node if n.op_type == "Conv"]
    gemms = [[inits[x] for x in n.input[1:] if x in inits] for n in g.node if n.op_type == "Gemm"]
    model = Compact().eval()
    # Execution order: stem, then per block its conv (folded, with bias) and its skip (no bias).
    folded = [(model.stem[0], model.stem[1])] + [(b.conv, b.bn) for b in model.blocks]
    skips = [b.skip[1] for b in model.blocks if b.skip is not None]
    with_bias = [c for c in convs if len(c) == 2]
    no_bias = [c for c in convs if len(c) == 1]
    if len(with_bias) != len(folded) or len(no_bias) != len(skips) or len(gemms) != 2:
        raise SystemExit(f"{path}: its graph does not match the Compact architecture of this tree")
    with torch.no_grad():
        for (conv, bn), (w, b) in zip(folded, with_bias):
            if tuple(conv.weight.shape) != w.shape:
                raise SystemExit(f"{path}: conv weight {w.shape} where {tuple(conv.weight.shape)} was expected")
            conv.weight.copy_(torch.from_numpy(np.array(w)))
            # BatchNorm as identity + bias in eval mode: (x - 0) / sqrt(1 - eps + eps) * 1 + b.
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(np.array(b)))
        for conv, (w,) in zip(skips, no_bias):
            conv.weight.copy_(torch.from_numpy(np.array(w)))
        for lin, (w, b) in zip([model.head[0], model.head[3]], gemms):
            lin.weight.copy_(torch.from_numpy(np.array(w)))
            lin.bias.copy_(torch.from_numpy(np.array(b)))
    return model, meta


def fine_tune(model: Compact, x: np.ndarray, y: np.ndarray, epochs: int, lr: float, seed: int,
              on_epoch=None, head_only: bool = False) -> dict:
    """Adam on the beta-NLL of the shipped recipe; BatchNorm statistics frozen (they were folded).

    ``on_epoch(epoch, model)`` (1-based), if given, is called after each epoch (early stopping);
    ``head_only`` trains the fully connected head alone (the convolutions keep the base's features)."""
    engine.set_seed(seed)
    trained = model.head if head_only else model
    for q in model.parameters():
        q.requires_grad_(not head_only)
    for q in trained.parameters():
        q.requires_grad_(True)
    opt = torch.optim.Adam(trained.parameters(), lr=lr)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    g = torch.Generator().manual_seed(seed)
    hist = {"loss": []}
    for _ in range(epochs):
        model.train()
        for m in model.modules():
            if isinstance(m, nn.BatchNorm1d):
                m.eval()
        perm = torch.randperm(len(xt), generator=g)
        tot, nb = 0.0, math.ceil(len(xt) / 64)
        for b in range(nb):
            idx = perm[b * 64 : (b + 1) * 64]
            xb = engine._augment(xt[idx], g)
            loss = beta_nll(model(xb), yt[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach())
        hist["loss"].append(tot / max(nb, 1))
        if on_epoch is not None:
            model.eval()
            on_epoch(len(hist["loss"]), model)
    model.eval()
    return hist


def paths_of(w: Windows) -> np.ndarray:
    """The flight of each window (dataset/path): the cross-validation's folds."""
    return np.array([f"{m.get('dataset')}/{m.get('path')}" for m in w.meta])


def flights(w: Windows) -> list[str]:
    return sorted({f"{m.get('dataset')}/{m.get('path')}" for m in w.meta})


def label_source(w: Windows) -> str:
    src = sorted({str(m.get("label", "reference")) for m in w.meta})
    return ",".join(src)


def base_record(path: str | Path) -> dict:
    """How a fitted model names the model it was fine-tuned from."""
    meta = json.loads(Path(path).with_suffix(".json").read_text())
    return {"name": meta.get("name"), "onnx": str(path), "sha256": sha256_file(path),
            "train_sessions": (meta.get("training") or {}).get("train_sessions") or []}


def fitted_frame(base_meta: dict, train_w: Windows, refused: bool) -> str:
    """The label frame of a model fitted from ``base_meta``'s: the base's where the fit was refused
    (its outputs are the base's, only its variance grown), else the fitting windows' (the fit
    regressed their labels). A base exported before the key: the frame its platform's labels were."""
    if refused:
        out = base_meta.get("output") or {}
        return out.get("label_frame") or ("chord" if base_meta.get("platform") == "rc-car" else "heading")
    return label_frame(train_w)


def export_fitted(model: Compact, out: Path, *, platform: str, norm: dict, base: dict | None, train_w: Windows,
                  data_w: Windows, val: Windows, before: dict | None, epochs: int, lr: float, seed: int,
                  hist: dict, wall_s: float, recipe: str | None = None, extra: dict | None = None,
                  frame: str | None = None, variance_calibrated: dict | None = None) -> dict:
    """ONNX + mqnav-model/1 metadata of a fitted model: the base model, the flights, the label
    source and the validation figures (issue 12 item 2). ``extra`` is merged into ``training``.
    ``frame``: the output's label frame (default: the fitting windows'); ``variance_calibrated``:
    the variance factors folded into the model (``cvfit.calibration``), None where not calibrated."""
    validation = None
    if len(val):
        validation = metrics("compact", predict(model, normalise(val.inputs, val.imus, norm)), val.labels)
        validation["windows"] = len(val)
        validation["labels"] = label_source(val)
        validation["flights"] = flights(val)
        validation["trivial"] = trivial_metrics(train_w.labels, val.labels)
        if before is not None:
            validation["base_model"] = before
    datasets = sorted({str(m.get("dataset")) for m in data_w.meta})
    sessions = sorted({str(m.get("session")) for m in train_w.meta})
    training = {"data": [CITATIONS.get(d, d) for d in datasets], "base_model": base,
                "flights": flights(train_w), "sessions": sessions,
                # every session the weights have seen (the base's too): `mqnav eval` tells held-out paths by it
                "train_sessions": sorted(set(sessions) | set((base or {}).get("train_sessions", []))),
                "label_source": label_source(train_w), "windows": len(train_w), "epochs": epochs, "lr": lr,
                "seed": seed, "torch": torch.__version__,
                "recipe": recipe or ("fine-tune (BatchNorm frozen), beta-NLL" if base else
                                     "from no model, shipped recipe"),
                "loss": hist["loss"], "wall_s": wall_s}
    training.update(extra or {})
    return write_model(model, out, dict(name=out.stem, architecture="compact", platform=platform, norm=norm,
                                        training=training, validation=validation,
                                        label_frame=frame or label_frame(train_w),
                                        variance_calibrated=variance_calibrated))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--windows", required=True, help="training windows (mqnav windows --out)")
    p.add_argument("--val", help="validation windows; default: 20 %% of the flights held out")
    p.add_argument("--base", help="ONNX model to fine-tune (default: start from no model)")
    p.add_argument("--out", required=True, help="output .onnx (its .json beside it)")
    p.add_argument("--platform", default=None, help="default: the base model's, else the windows'")
    p.add_argument("--method", choices=("cv", "finetune"), default="cv",
                   help="with --base: cross-validated fit with refusal (default) or plain fine-tuning")
    p.add_argument("--epochs", type=int, default=None, help="default 15 fine-tuning, 40 from no model")
    p.add_argument("--lr", type=float, default=None, help="default 3e-4 fine-tuning, 2e-3 from no model")
    p.add_argument("--min-windows", type=int, default=MIN_WINDOWS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mqnav", help="mqnav binary for the OOD statistics (default: $MQNAV_BIN/mqnav, else on PATH)")
    p.add_argument("--no-ood-stats", dest="ood", action="store_false",
                   help="export without out-of-distribution statistics (mqnavd warns: the detector alone gates it)")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    binary = oodstats.mqnav_bin(a.mqnav)
    w = load_windows(a.windows)
    if a.val:
        val = load_windows(a.val)
        train_w = w
    else:
        fl = flights(w)
        held = set(fl[:: 5]) if len(fl) >= 2 else set()
        key = paths_of(w)
        is_val = np.isin(key, sorted(held))
        train_w, val = w.subset(~is_val), w.subset(is_val)
    if len(train_w) < a.min_windows:
        sys.exit(f"{a.windows}: {len(train_w)} training windows, at least {a.min_windows} needed "
                 f"({a.min_windows - len(train_w)} more: about {math.ceil((a.min_windows - len(train_w)) / 2 / 60)} "
                 "more minutes of flight at stride 60)")
    if a.ood and not (a.base and not oodstats.ood_path(a.base).exists()):
        oodstats.check_binary(binary, len(train_w))
    y = targets_for("compact", train_w.labels)
    if a.base:
        model, base_meta = load_compact_from_onnx(a.base)
        norm = base_meta["normalisation"]
        x = normalise(train_w.inputs, train_w.imus, norm)
        xv = normalise(val.inputs, val.imus, norm)
        before = metrics("compact", predict(model, xv), val.labels) if len(val) else None
        epochs, lr = a.epochs or 15, a.lr or 3e-4
        cv, recipe = None, None
        if a.method == "cv":
            model, cv = cvfit.fit_vehicle(model, x, y, train_w.labels, paths_of(train_w),
                                          np.array([m.get("start", 0) for m in train_w.meta], float), a.seed)
            epochs, lr, hist, recipe = cv["epochs"] or 0, cvfit.LR, {"loss": []}, cvfit.RECIPE
        else:
            hist = fine_tune(model, x, y, epochs, lr, a.seed)
        platform = a.platform or base_meta.get("platform")
        base = base_record(a.base)
        frame = fitted_frame(base_meta, train_w, refused=bool(cv and cv["refused"]))
    else:
        norm = compute_normalisation(train_w)
        x = normalise(train_w.inputs, train_w.imus, norm)
        before = None
        epochs, lr = a.epochs or 40, a.lr or 2e-3
        cfg = TrainConfig(name="compact", lr=lr, dropout=0.1, epochs=epochs, seed=a.seed, progress=False,
                          desc="fit")
        model, hist = engine.train(cfg, x, y)
        platform = a.platform or str(train_w.meta[0].get("platform"))
        base, cv, recipe, frame = None, None, None, None
    meta = export_fitted(model, Path(a.out), platform=platform, norm=norm, base=base, train_w=train_w,
                         data_w=w, val=val, before=before, epochs=epochs, lr=lr, seed=a.seed, hist=hist,
                         wall_s=time.perf_counter() - t0, recipe=recipe, extra={"cv": cv} if cv else None,
                         frame=frame, variance_calibrated=cv and cvfit.calibration(cv))
    out, validation = Path(a.out), meta["validation"]
    ood = oodstats.complete(out, base=a.base, windows=[a.windows], binary=binary, enabled=a.ood)
    print(json.dumps({"onnx": str(out), "training_windows": len(train_w), "validation": validation, "ood": ood,
                      "cv_choice": cv and {"chosen": cv["chosen"], "refused": cv["refused"],
                                           "variance_factor": cv["variance"]["factor"]},
                      "wall_s": round(time.perf_counter() - t0, 1), "sha256": meta["sha256"]}, indent=2))


if __name__ == "__main__":
    main()
