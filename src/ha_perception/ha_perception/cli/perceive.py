"""``ha perceive``: draw dSLATE slot masks over an image.

Heavy imports (torch) stay inside the run function so that ``ha --help`` starts fast.
"""
from __future__ import annotations

import argparse

from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import UsageError
from ha_msgs_py.fields import bounded_int

__all__ = ["register"]

#: the most pixels the output panel may hold (256 MB of RGB): ``--scale`` times an image's side
MAX_OUTPUT_PIXELS = 1 << 26


def register(subparsers) -> None:
    """Add ``perceive`` to the ``ha`` command."""
    q = subparsers.add_parser("perceive", help="draw dSLATE slot masks over an image")
    q.add_argument("--checkpoint",
                   help="checkpoint directory or file (default: the one shipped for --env)")
    q.add_argument("--env", choices=ENV_NAMES, help="use the shipped checkpoint of this env")
    q.add_argument("--image", required=True, help="input image (PNG/JPEG, RGB)")
    q.add_argument("--out", required=True, help="output PNG")
    q.add_argument("--slots", type=bounded_int(1, 128),
                   help="number of slots K (default: the training K)")
    q.add_argument("--iterations", type=bounded_int(1, 100),
                   help="slot-attention iterations (default: 7)")
    q.add_argument("--scale", type=bounded_int(1, 64), default=4,
                   help="pixel magnification of the output")
    q.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    q.set_defaults(func=run_perceive)


def run_perceive(args: argparse.Namespace) -> int:
    from pathlib import Path

    import imageio.v3 as iio

    from ha_msgs_py.files import atomic_write_bytes, read_image

    from ..api import Perception, default_checkpoint
    from ..render import mask_panel

    if not args.checkpoint and not args.env:
        raise UsageError("give --checkpoint or --env")
    try:  # before the model loads: a bad picture is refused at once
        image = read_image(args.image)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if image.ndim == 2:
        image = image[..., None].repeat(3, -1)
    if image.ndim != 3 or image.shape[0] != image.shape[1]:
        raise UsageError(f"{args.image}: square RGB images only, got shape {image.shape}")
    image = image[..., :3]  # uint8 (read_image)
    perception = Perception.from_checkpoint(args.checkpoint or default_checkpoint(args.env),
                                            args.device)
    slots = args.slots or perception.num_slots
    side = image.shape[0] * args.scale
    if side * side * (slots + 2) > MAX_OUTPUT_PIXELS:
        raise UsageError(f"the output would be {side} x {side * (slots + 2)} pixels, more than "
                         f"{MAX_OUTPUT_PIXELS}; use a smaller --scale")
    entities = perception.encode(image[None], num_slots=args.slots, iterations=args.iterations)
    panel = mask_panel(image, entities.attn[0], args.scale)
    # encoded in memory, written atomically: a full disk is one line naming the file
    atomic_write_bytes(args.out, iio.imwrite("<bytes>", panel,
                                             extension=Path(args.out).suffix or ".png"))
    print(f"{args.out}: {entities.num_slots} slots, masks per slot (tokens) "
          + " ".join(f"{m:.1f}" for m in entities.mass()[0]))
    return 0
