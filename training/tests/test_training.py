import numpy as np
import torch

from mqnav_training.engine import TrainConfig, beta_nll, metrics, train, trivial_metrics
from mqnav_training.models import Compact


def test_beta_nll_zero_is_gaussian_nll():
    torch.manual_seed(0)
    out, y = torch.randn(8, 6), torch.randn(8, 3)
    ref = torch.nn.GaussianNLLLoss(full=False, eps=1e-12)(out[:, :3], y, torch.exp(out[:, 3:]))
    assert torch.allclose(beta_nll(out, y, beta=0.0), ref, atol=1e-6)


def test_nll_decreases_on_tiny_batch():
    torch.manual_seed(0)
    m = Compact()
    x = torch.randn(16, 6, 120)
    y = torch.randn(16, 3) * 0.5 + torch.tensor([1.5, 0.0, 0.0])
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        loss = beta_nll(m(x), y, beta=0.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 0.3, losses


def test_train_loop_runs(tiny_windows):
    from mqnav_training.data import compute_normalisation, load_windows, normalise
    w = load_windows(tiny_windows)
    x = normalise(w.inputs, w.imus, compute_normalisation(w))
    cfg = TrainConfig(name="compact", epochs=2, batch=8, warmup_epochs=1, progress=False)
    model, hist = train(cfg, x, w.labels[:, 2:5].astype(np.float32))
    assert hist["epochs_run"] == 2 and all(np.isfinite(hist["loss"]))
    with torch.no_grad():
        out = model(torch.from_numpy(x)).numpy()
    r = metrics("compact", out, w.labels)
    assert {"drmse_m", "dmax_m", "dh_rmse_m", "windows", "z_rms"} <= set(r)
    t = trivial_metrics(w.labels, w.labels)
    assert t["drmse_m"] > 0
