"""Every figure of the project is written here: a PNG quantised to a 256-colour palette
(Pillow, which matplotlib requires), so committed reports stay small; line plots lose
nothing visible."""

from __future__ import annotations

from pathlib import Path


def compact_png(path) -> None:
    """Rewrite a PNG in place with a 256-colour palette (adaptive), optimised."""
    from PIL import Image
    with Image.open(path) as im:
        q = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    q.save(path, optimize=True)


def save_png(fig, path, **kwargs) -> Path:
    """fig.savefig(path, **kwargs), then compacted."""
    fig.savefig(path, **kwargs)
    compact_png(path)
    return Path(path)
