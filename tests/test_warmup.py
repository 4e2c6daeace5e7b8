"""The compiled kernels are loaded when the node starts, not in its first cycles (topside/warmup.py)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

PROBE = textwrap.dedent("""
    import numpy as np
    from numba.core.registry import CPUDispatcher

    import pcc.arcs, pcc.geometry, topside.controllers, topside.estimation, topside.landing, topside.load
    import topside.shape, topside.tension
    from lab.harness import LockstepSystem
    from sim.plant import Plant
    from topside.config import TopsideConfig
    from topside.warmup import warm_up

    MODULES = (pcc.arcs, pcc.geometry, topside.controllers, topside.estimation, topside.landing, topside.load,
               topside.shape, topside.tension)

    def signatures():
        return {f"{m.__name__}.{name}": set(f.signatures) for m in MODULES for name, f in vars(m).items()
                if isinstance(f, CPUDispatcher)}

    config = TopsideConfig().replace(load={"landing_fit_s": 0.1})
    warm_up(config)
    before = signatures()
    assert sum(map(len, before.values())) >= 10, before
    with LockstepSystem(config, Plant()) as system:  # zeroed, ACTIVE, a goal held under control, a landing
        system.run_for(3.0)
        system.goto_config(np.radians([-90, 40, -90, 10, -90, 35]))
        system.run_for(8.0)
        system.sim_command("payload", mass_kg=0.3)
        system.run_for(1.0)
        assert system.topside.writes > 50
        assert system.topside.landing.last is not None  # the detector fitted, and told the landing
    added = {name: sigs - before.get(name, set()) for name, sigs in signatures().items()}
    print({name: sorted(map(str, sigs)) for name, sigs in added.items() if sigs})
""")


def test_after_the_warm_up_a_controlled_arm_needs_no_kernel_compiled_or_loaded():
    # In a process of its own: kernels other tests compiled in this one would hide one the warm-up missed.
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "{}"
