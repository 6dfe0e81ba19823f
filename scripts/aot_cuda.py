"""Compile hopper's CUDA kernels ahead of time, on a machine without a GPU.

    WARP_CACHE_PATH=.wcache python scripts/aot_cuda.py [ARCH]   (default 90: H100/H200)

Warp compiles a module on its first launch, about a minute per precision on a
GPU machine.  NVRTC ships inside the warp-lang wheel, so the CUDA binaries can be
built anywhere: a tiny float64 simulation registers the kernels exactly as a
campaign does (a module's hash depends on the set of kernels in it), then
`wp.compile_aot_module` writes cubin and PTX for ARCH into the kernel cache.
Copy that cache to the GPU machine and point WARP_CACHE_PATH at it there
(docs/gpu.md, "Kernel cache").  Build it from the same tree as the installed
hopper: a changed kernel changes its module's hash.
"""

import sys
from dataclasses import replace

import warp as wp

from hopper.bench import scaled_scene
from hopper.config import preset
from hopper.engine import Simulation, TrialSpec

arch = int(sys.argv[1]) if len(sys.argv) > 1 else 90
cfg = scaled_scene(preset("paper"), 50)
for integrator, dt in (("rk4", 0.1), ("implicit", 10.0)):
    c = replace(cfg, numerics=replace(cfg.numerics, integrator=integrator, dt=dt))
    Simulation(c, [TrialSpec(c.scene.w_over_d, c.physics.g, 1)], "cpu").run(max_steps=2)
for name in (
    "hopper.kernels.cg",
    "hopper.kernels.exact",
    "hopper.kernels.implicit",
    "hopper.kernels.lagged",
    "hopper.kernels.neighbors",
    "hopper.kernels.step_end",
    "hopper.kernels.trial_state",
):
    for use_ptx in (False, True):
        for path in wp.compile_aot_module(name, arch=arch, use_ptx=use_ptx):
            print(path)
