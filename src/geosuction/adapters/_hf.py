"""Loading Hugging Face models, shared by the ``local_detector`` and ``sam2`` adapters.

Imported only by those two modules, after their ``require`` block has imported
torch and transformers.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["default_device", "loading"]


def default_device(device: str | None) -> str:
    """``device``, or ``"cuda"`` when torch sees a GPU, else ``"cpu"``."""
    if device is not None:
        return device
    return "cuda" if torch.cuda.is_available() else "cpu"


@contextmanager
def loading(what: str, model: str, local_files_only: bool) -> Iterator[None]:
    """Turn the ``OSError`` of a ``from_pretrained`` in the block into a one-line ``ValueError``
    naming the model (``"cannot load SAM2 model ..."``)."""
    try:
        yield
    except OSError as exc:
        raise ValueError(
            f"cannot load {what} model {model!r} (local_files_only={local_files_only}): "
            f"{str(exc).splitlines()[0]}"
        ) from None
