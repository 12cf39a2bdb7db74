"""One sweep's compile and stepping time in this process (sphere_md.compile_cache.compile_time), for A/B runs of
two trees: the quick grid's m_e = m / 2 reading by radius (R = 5, 20, N = 100, 3 replicas, 30 000 steps).

    cd /tmp && PYTHONPATH=TREE SPHERE_MD_CACHE_DIR=CACHE python TREE/benchmarks/sweep_compile_ab.py LABEL

Run each tree twice with its own cache folder (cold, then warm), alternating the trees; docs/results/performance.md
(session 17) has the figures.  A benchmark, not a test.
"""

import sys
import time

import sphere_md as sm
from sphere_md.compile_cache import compile_time


def main(label: str) -> None:
    params = sm.Params(gamma_n=12.5, gamma_s=12.5)
    with compile_time() as compiled:
        started = time.perf_counter()
        sm.sweep(params, [5.0, 20.0], [100], replicas=3, steps=30000, dt=2e-3, record_every=100, chunk_steps=50000)
        wall = time.perf_counter() - started
    print(f"{label}: wall {wall:.2f} s, compiling {compiled.seconds:.2f} s ({compiled.programs} programs, "
          f"{compiled.loaded} loaded), stepping {wall - compiled.seconds:.2f} s ({sm.__file__})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "this tree")
