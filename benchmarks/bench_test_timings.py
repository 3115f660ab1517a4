"""Timings that used to be wall-clock assertions inside tests (tests pin behaviour; speed is measured here).

Prints, writes nothing:

- the hub probe on an unreachable host with ``timeout_s=0.5`` (tests/models/test_text_encoder.py checks that a
  hanging connection counts as unreachable; here: how long the give-up takes, expected about 0.5-1 s);
- ``CLIPTextEncoder`` failing offline for missing weights (tests check that no network probe happens);
- ``RestFrameBPS.posed`` on 200 windows x 1024 basis points (tests check the values against one window at a time).

    .venv/bin/python benchmarks/bench_test_timings.py
"""

from __future__ import annotations

import os
import tempfile
import time

import torch
import trimesh
from _common import timeit

from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.data.bps import RestFrameBPS, basis_points
from mamihoi.data import text_encoder
from mamihoi.data.text_encoder import CLIPTextEncoder, TextEncoderWeightsError


def _offline_failure() -> None:
    os.environ["HF_HUB_OFFLINE"] = "1"
    with tempfile.TemporaryDirectory() as cache:
        try:
            CLIPTextEncoder("ViT-B-32", pretrained="laion2b_s34b_b79k", cache_dir=cache)
        except TextEncoderWeightsError:
            return
    raise RuntimeError("expected TextEncoderWeightsError: are CLIP weights cached on this machine?")


def main() -> None:
    torch.set_num_threads(1)
    rows = []
    start = time.perf_counter()
    reachable = text_encoder.hub_reachable("unreachable.invalid", 443, timeout_s=0.5)
    rows.append(("hub probe, unreachable host, timeout 0.5 s", time.perf_counter() - start, f"reachable={reachable}"))
    offline = timeit(_offline_failure, repeats=3)
    rows.append(("CLIPTextEncoder offline, missing weights", offline["median"], "median of 3"))

    bps = RestFrameBPS(trimesh.creation.box(extents=(0.6, 0.4, 0.8)))
    windows = 200
    rot = axis_angle_to_matrix(torch.randn(windows, 3, generator=torch.Generator().manual_seed(0)))
    zeros = torch.zeros(windows, 3)
    posed = timeit(lambda: bps.posed(basis_points(), rot, zeros, zeros), repeats=3)
    rows.append((f"RestFrameBPS.posed, {windows} windows x 1024 points", posed["median"], "median of 3"))

    width = max(len(name) for name, _, _ in rows)
    for name, seconds, note in rows:
        print(f"{name:<{width}}  {seconds:8.3f} s  {note}")


if __name__ == "__main__":
    main()
