"""What a fleet process does once its start-up is over and its run begins."""

from __future__ import annotations

import gc


def freeze_start_up_objects() -> None:
    """Move everything start-up made (modules, entities, specs, controllers: it lives to the
    end) out of the garbage collector's way, so that a full collection during the run scans
    only what the run allocates. Before, gen-2 pauses of 38-55 ms mid-run were measured in the
    world and the hosts of a realtime N = 100 run: a late tick at 50 Hz."""
    gc.collect()
    gc.freeze()
