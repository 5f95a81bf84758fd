"""Classification report and normalised confusion matrix (thesis Table 4.2, Figure 4.3). No I/O
except `plot_confusion`, which writes a PNG with matplotlib (the `plots` extra)."""

from __future__ import annotations

import numpy as np


def confusion_matrix(y_true, y_pred, n_classes: int) -> np.ndarray:
    """Counts (true, predicted)."""
    cm = np.zeros((n_classes, n_classes), np.int64)
    np.add.at(cm, (np.asarray(y_true, int), np.asarray(y_pred, int)), 1)
    return cm


def normalise_rows(cm: np.ndarray) -> np.ndarray:
    """Each true class's row divided by its support (rows of absent classes stay 0)."""
    support = cm.sum(1, keepdims=True)
    return np.divide(cm, support, out=np.zeros(cm.shape, float), where=support > 0)


def classification_report(y_true, y_pred, classes: list[str]) -> tuple[str, dict]:
    """Precision, recall, F1 and support per class, accuracy, macro and weighted averages."""
    cm = confusion_matrix(y_true, y_pred, len(classes))
    tp = np.diag(cm).astype(float)
    predicted, support = cm.sum(0), cm.sum(1)
    precision = np.divide(tp, predicted, out=np.zeros_like(tp), where=predicted > 0)
    recall = np.divide(tp, support, out=np.zeros_like(tp), where=support > 0)
    f1 = np.divide(2 * precision * recall, precision + recall, out=np.zeros_like(tp),
                   where=(precision + recall) > 0)
    total = int(support.sum())
    accuracy = float(tp.sum() / total) if total else 0.0
    rows = [f"{'':>14} {'precision':>9} {'recall':>9} {'f1-score':>9} {'support':>8}"]
    for i, name in enumerate(classes):
        rows.append(f"{name:>14} {precision[i]:9.4f} {recall[i]:9.4f} {f1[i]:9.4f} {support[i]:8d}")
    weights = support / max(total, 1)
    rows.append(f"{'accuracy':>14} {'':9} {'':9} {accuracy:9.4f} {total:8d}")
    rows.append(f"{'macro avg':>14} {precision.mean():9.4f} {recall.mean():9.4f} {f1.mean():9.4f} {total:8d}")
    rows.append(f"{'weighted avg':>14} {(precision * weights).sum():9.4f} {(recall * weights).sum():9.4f} "
                f"{(f1 * weights).sum():9.4f} {total:8d}")
    summary = {"accuracy": accuracy, "errors": int(total - tp.sum()), "support": total,
               "macro_f1": float(f1.mean()),
               "per_class": {name: {"precision": float(precision[i]), "recall": float(recall[i]),
                                    "f1": float(f1[i]), "support": int(support[i])}
                             for i, name in enumerate(classes)}}
    return "\n".join(rows), summary


def plot_confusion(cm: np.ndarray, classes: list[str], path, title: str = "Normalised confusion matrix") -> None:
    from rig.learn.plots import pyplot

    plt = pyplot()

    norm = normalise_rows(cm)
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(classes), 0.6 + 0.7 * len(classes)), dpi=110)
    im = ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right")
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("Predicted label")
    ax.set_ylabel("True label")
    ax.set_title(title)
    if len(classes) <= 16:
        for i in range(len(classes)):
            for j in range(len(classes)):
                if norm[i, j] > 0:
                    ax.text(j, i, f"{norm[i, j]:.3f}".rstrip("0").rstrip("."), ha="center", va="center",
                            fontsize=8, color="white" if norm[i, j] > 0.5 else "black")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
