"""Rendering speed: pairs per second of one process at 160x128 and 320x256, rendering
alone and with writing the scene folder. Rates are per CPU second of this process, so
other load on a shared machine does not distort them; the wall-clock rate is printed
beside them.

Run: python -m scanalign.synth.benchmark [--pairs 60]
A dataset run with --workers W renders about W times the one-process rate when W cores
are free.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from scanalign.geometry.raycast import MeshCaster
from scanalign.io.pairs import write_pair
from scanalign.synth.backgrounds import NUM_BACKGROUNDS, panorama
from scanalign.synth.dataset import scene_rng
from scanalign.synth.objects import build_mesh, library_objects
from scanalign.synth.pair import render_pair
from scanalign.synth.sampling import PairOptions

SIZES = ((160, 128), (320, 256))


def measure(width: int, height: int, pairs: int, folder: Path) -> tuple[float, float, float]:
    """(render-only, render+write, render+write wall-clock) pairs per second over `pairs`
    scenes of the train objects, with meshes and backgrounds prepared beforehand (as a
    long run has them)."""
    objects = library_objects("train")
    casters = {spec: MeshCaster(*build_mesh(spec), nthreads=1) for spec in objects}
    options = PairOptions(width=width, height=height, light="mixed")
    scenes = [render_pair(objects[i % len(objects)], scene_rng(0, "train", i), options,
                          caster=casters[objects[i % len(objects)]]) for i in range(pairs)]
    wall, start = time.perf_counter(), time.process_time()
    for i in range(pairs):
        spec = objects[i % len(objects)]
        render_pair(spec, scene_rng(0, "train", i), options, caster=casters[spec])
    render_time = time.process_time() - start
    start = time.process_time()
    for i, scene in enumerate(scenes):
        target = folder / f"{width}x{height}-{i:05d}"
        target.mkdir()
        write_pair(target, scene)
    write_time = time.process_time() - start
    wall = time.perf_counter() - wall
    return pairs / render_time, pairs / (render_time + write_time), pairs / wall


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=60)
    args = parser.parse_args(argv)
    for index in range(NUM_BACKGROUNDS):
        panorama(index)
    print(f"command: {Path(sys.executable).name} -m scanalign.synth.benchmark --pairs {args.pairs}")
    print("one process, Embree 1 thread, mixed light, train objects")
    with tempfile.TemporaryDirectory() as tmp:
        for width, height in SIZES:
            render_rate, total_rate, wall_rate = measure(width, height, args.pairs, Path(tmp))
            minutes = 20_000 / (2 * total_rate) / 60
            print(f"{width}x{height}: {render_rate:6.1f} pairs/s rendering, {total_rate:6.1f} "
                  f"pairs/s with writing (per CPU second; wall clock {wall_rate:.1f}); "
                  f"20 000 pairs with 2 free cores ~ {minutes:.1f} min")


if __name__ == "__main__":
    main()
