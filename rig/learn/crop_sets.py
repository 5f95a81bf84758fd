"""Crop datasets on disk: crops stored as 8-bit images, and the class-balanced train/test split.

The crop recipes themselves are the classifier's run-time preprocessing (rig.vision.crops); this module is
only how their crops are stored and split.
"""

from __future__ import annotations

import numpy as np


def quantise_crop(crop: np.ndarray) -> np.ndarray:
    """A 0..1 crop as the 8-bit image it is stored as (a fixed scale, no stretch)."""
    return np.clip(np.rint(crop * 255.0), 0, 255).astype(np.uint8)


def dequantise_crop(crop: np.ndarray) -> np.ndarray:
    """A stored 8-bit crop back to 0..1 float32."""
    return crop.astype(np.float32) / 255.0


def balanced_split(labels, test_fraction: float = 0.2, seed: int = 0):
    """Indices (train, test): every class cut to the smallest class's count, then split per class."""
    labels = np.asarray(labels)
    rng = np.random.default_rng(seed)
    classes, counts = np.unique(labels, return_counts=True)
    if len(classes) == 0:
        return np.array([], int), np.array([], int)
    keep = int(counts.min())
    n_test = int(round(keep * test_fraction))
    train, test = [], []
    for cls in classes:
        idx = rng.permutation(np.flatnonzero(labels == cls))[:keep]
        test.extend(idx[:n_test])
        train.extend(idx[n_test:])
    return np.sort(np.array(train, int)), np.sort(np.array(test, int))
