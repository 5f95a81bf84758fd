"""Training and ONNX export of the LED-ID CNNs (needs the `train` extra: torch, onnx).

Networks that classify 150×150 grey crops:
- `ThesisNet` ("thesis"), Table 4.5: conv 32×3×3, ReLU, batch norm, 2×2 max-pool, dropout 0.25,
  dense 256, ReLU, batch norm, dropout 0.5, dense N, softmax (46 M parameters; Adam 1e-4,
  batch 64, as Table 4.1), on the thesis's letterbox crops;
- `SmallNet` ("small"), the Pi model: four strided 3×3 convolutions (12-24-32-48 channels, batch
  norm, ReLU) down to a 10×10 map, dropout, one dense layer; about 60 k parameters and 8 M
  multiply-adds, on fixed-time crops (crops.rows_crop, a window of a fixed rolling-shutter time
  span), with a one-cycle learning rate;
- `StripeNet` ("stripe"), an experiment: the crop's row profile through a 1-D CNN.
All are exported with a softmax so the ONNX output is the class probabilities.
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import torch
from torch import nn

from rig import __version__
from rig.learn.onnx_meta import stamp_metadata
from rig.progress import progress
from rig.vision.crops import CROP_SIZE, DISC_RECIPE, LETTERBOX_RECIPE, ROWS_RECIPE, ROWS_SPAN_US

log = logging.getLogger("rig.learn.train")


class ThesisNet(nn.Module):
    def __init__(self, n_classes: int, size: int = CROP_SIZE):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(1, 32, 3, padding=1), nn.ReLU(), nn.BatchNorm2d(32), nn.MaxPool2d(2), nn.Dropout(0.25))
        flat = 32 * (size // 2) ** 2
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(flat, 256), nn.ReLU(), nn.BatchNorm1d(256), nn.Dropout(0.5),
            nn.Linear(256, n_classes))

    def forward(self, x):
        return self.head(self.features(x))


SMALL_WIDTHS = (12, 24, 32, 48)


def _conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU())


class SmallNet(nn.Module):
    def __init__(self, n_classes: int, size: int = CROP_SIZE, widths=SMALL_WIDTHS):
        super().__init__()
        chans = (1, *widths)
        self.features = nn.Sequential(*[_conv(a, b) for a, b in zip(chans, chans[1:])])
        side = size
        for _ in widths:
            side = (side + 1) // 2
        self.head = nn.Sequential(nn.Flatten(), nn.Dropout(0.2), nn.Linear(chans[-1] * side * side, n_classes))

    def forward(self, x):
        return self.head(self.features(x))


def _conv1d(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(cin, cout, 5, stride=stride, padding=2, bias=False), nn.BatchNorm1d(cout), nn.ReLU())


class StripeNet(nn.Module):
    """The Pi model: the crop's row profile through a small 1-D CNN.

    Stripes are horizontal, so a crop's information is in its rows: per row, the mean level of
    the lit pixels (the on-fraction of that row) and the share of the row that is lit (the
    disc's chord). A 1-D CNN with global pooling reads the period from those two signals
    wherever the disc sits in the letterbox; the period in crop pixels, over a disc scaled to
    150 px, is what tells the LEDs apart.
    """

    def __init__(self, n_classes: int, size: int = CROP_SIZE, widths=(16, 32, 48, 64), lit_level: float = 0.1):
        super().__init__()
        self.lit_level = lit_level
        chans = (2, *widths)
        self.features = nn.Sequential(*[_conv1d(a, b, 1 if i == 0 else 2) for i, (a, b) in enumerate(zip(chans, chans[1:]))])
        self.head = nn.Sequential(nn.Dropout(0.2), nn.Linear(2 * chans[-1], n_classes))

    def forward(self, x):
        lit = (x > self.lit_level).to(x.dtype)
        count = lit.sum(dim=3)                                   # (N, 1, H) lit pixels per row
        level = (x * lit).sum(dim=3) / (count + 1.0)
        signal = torch.cat([level, count / x.shape[3]], dim=1)   # (N, 2, H)
        f = self.features(signal)
        return self.head(torch.cat([f.mean(dim=2), f.amax(dim=2)], dim=1))


ARCHITECTURES = {"small": (SmallNet, 2e-3), "thesis": (ThesisNet, 1e-4), "stripe": (StripeNet, 3e-3)}   # Adam lr
# the thesis net sees the thesis's letterbox; the small one the fixed-time crop (crops.rows_crop),
# which beat the whole-disc crop (crops.disc_crop) on discs cut by the border (models/README.md)
RECIPE = {"small": ROWS_RECIPE, "thesis": LETTERBOX_RECIPE, "stripe": DISC_RECIPE}


class _WithSoftmax(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x):
        return torch.softmax(self.net(x), dim=1)


def _flip_batch(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """The thesis's augmentation: random horizontal and vertical flips."""
    n = x.shape[0]
    h = torch.rand(n, generator=generator) < 0.5
    v = torch.rand(n, generator=generator) < 0.5
    x = x.clone()
    x[h] = x[h].flip(3)
    x[v] = x[v].flip(2)
    return x


def train(arch: str, crops: np.ndarray, labels: np.ndarray, n_classes: int, epochs: int,
          batch_size: int = 64, seed: int = 0, lr: float | None = None, threads: int = 1) -> nn.Module:
    """Train `arch` on crops (N, S, S) in 0..1; returns the network in eval mode."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    net_cls, default_lr = ARCHITECTURES[arch]
    net = net_cls(n_classes, crops.shape[-1])
    opt = torch.optim.Adam(net.parameters(), lr=lr or default_lr)
    steps = epochs * max(1, len(crops) // batch_size)
    # the thesis trained at a constant rate; the small net converges better with one cycle
    schedule = (torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr or default_lr, total_steps=steps + epochs)
                if arch != "thesis" else None)
    loss_fn = nn.CrossEntropyLoss()
    x_all = torch.from_numpy(np.ascontiguousarray(crops, np.float32)).unsqueeze(1)
    y_all = torch.from_numpy(np.asarray(labels, np.int64))
    gen = torch.Generator().manual_seed(seed)
    for epoch in progress(range(epochs), "train", "epoch"):
        net.train()
        order = torch.randperm(len(x_all), generator=gen)
        started, total, correct = time.perf_counter(), 0.0, 0
        for start in range(0, len(order), batch_size):
            idx = order[start:start + batch_size]
            if len(idx) < 2:          # batch norm needs two samples
                continue
            xb, yb = _flip_batch(x_all[idx], gen), y_all[idx]
            opt.zero_grad()
            out = net(xb)
            loss = loss_fn(out, yb)
            loss.backward()
            opt.step()
            if schedule:
                schedule.step()
            total += float(loss.detach()) * len(idx)
            correct += int((out.argmax(1) == yb).sum())
        log.info("epoch %d/%d: loss %.4f, train accuracy %.4f (%.0f s)", epoch + 1, epochs,
                    total / len(order), correct / len(order), time.perf_counter() - started)
    return net.eval()


def predict(net: nn.Module, crops: np.ndarray, batch_size: int = 256) -> np.ndarray:
    with torch.no_grad():
        out = [torch.softmax(net(torch.from_numpy(np.ascontiguousarray(crops[i:i + batch_size], np.float32)).unsqueeze(1)), 1)
               for i in range(0, len(crops), batch_size)]
    return torch.cat(out).numpy()


def export(net: nn.Module, path, classes: list[str], frequencies_hz: list[float], arch: str,
           extra: dict | None = None, recipe: str | None = None, span_us: float = ROWS_SPAN_US) -> None:
    """Write `net` (+ softmax) as ONNX with its class names, input size, crop recipe (default:
    the arch's) and version in metadata_props; the fixed-time recipe also records `crop_span_us`."""
    size = CROP_SIZE
    dummy = torch.zeros(1, 1, size, size)
    torch.onnx.export(_WithSoftmax(net.eval()), (dummy,), str(path), dynamo=False, input_names=["crops"],
                      output_names=["probabilities"], dynamic_axes={"crops": {0: "n"}, "probabilities": {0: "n"}},
                      opset_version=17)
    recipe = recipe or RECIPE[arch]
    spans = {"crop_span_us": str(span_us)} if recipe == ROWS_RECIPE else {}
    meta = {"names": json.dumps(classes), "frequencies_hz": json.dumps(frequencies_hz), "imgsz": str(size),
            "preprocess": recipe, **spans, "version": __version__, "arch": arch,
            "parameters": str(sum(p.numel() for p in net.parameters())), **(extra or {})}
    stamp_metadata(path, meta)
