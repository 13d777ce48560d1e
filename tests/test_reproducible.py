"""The reference rollout bit for bit: as stored, and under every BLAS kernel and numba target
this CPU can run (``tmskills.reference_rollout``, ``docs/reproducibility.md``).

Why exact (hex floats), not 1e-9: from the scan to the pad pose every operation is either an
IEEE-754 addition, multiplication, division or square root in an order fixed by the code --
numpy elementwise operations and reductions (no BLAS: ``tmskills.cell.linalg``), numba code
compiled without fastmath (LLVM neither reorders nor fuses multiply-adds, whatever CPU it
targets), MuJoCo's C code (compiled once, no run-time CPU dispatch) -- or a C library
function (sin, cos, exp, pow, ...), whose x86-64 glibc picks the same variant on every CPU
with AVX2 and FMA. Basic operations are correctly rounded by the standard, so two such
machines with the stored versions agree in every bit. And only bits make sense here: sliding
contact turns one differing bit of the plan into ~1e-7 m of pad position within 0.3 s.

After a change meant to change the physics or the plans, regenerate the stored values:
``python scripts/reference_rollout.py --write``.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tmskills import reference_rollout as ref

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "reference_rollout.py"
REGENERATE = (
    "if the physics or the planner changed on purpose, regenerate the stored values: "
    f"python scripts/reference_rollout.py --write (then commit {ref.STORED.name}); "
    "if not, this machine computes differently: see docs/reproducibility.md"
)
# OpenBLAS's kernel families for x86-64, newest first, and the CPU feature each one needs.
OPENBLAS_KERNELS = (("SkylakeX", "AVX512F"), ("Haswell", "AVX2"), ("SandyBridge", "AVX"), ("Prescott", "SSE3"))


@pytest.fixture(scope="module")
def computed():
    return ref.fingerprints()


def test_the_reference_rollout_is_the_stored_one_to_the_last_bit(computed):
    stored = ref.load_stored()
    diffs = ref.differences(computed, stored["cases"])
    if not diffs:
        return
    here = ref.environment()
    unlike = {k: (here.get(k), v) for k, v in stored["environment"].items() if here.get(k) != v}
    report = "\n  ".join(diffs)
    if unlike:
        # Bit-identity is promised for the stored versions, C library and CPU class only.
        pytest.skip(
            f"the reference rollout differs, and so does this machine's set-up (here, stored): {unlike}\n  {report}"
        )
    pytest.fail(f"the reference rollout differs from the stored one:\n  {report}\n{REGENERATE}")


def _variants() -> dict[str, dict[str, str]]:
    """Environment settings that change which kernels run, for each one this CPU can run."""
    cpu = ref.cpu_features()
    variants = {
        f"OPENBLAS_CORETYPE={core}": {"OPENBLAS_CORETYPE": core} for core, needs in OPENBLAS_KERNELS if cpu.get(needs)
    }
    variants["NUMBA_CPU_NAME=generic"] = {"NUMBA_CPU_NAME": "generic"}
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__
    dispatched = " ".join(f for f in __cpu_dispatch__ if cpu.get(f))
    if dispatched:  # numpy's own SIMD loops off: its baseline code runs instead
        variants[f"NPY_DISABLE_CPU_FEATURES={dispatched}"] = {"NPY_DISABLE_CPU_FEATURES": dispatched}
    return variants


def test_no_blas_kernel_numba_target_or_numpy_simd_path_changes_a_bit(computed):
    # Two at a time: the machines this runs on have two cores.
    variants = list(_variants().items())
    results = {}
    for start in range(0, len(variants), 2):
        running = {
            name: subprocess.Popen(
                [sys.executable, str(SCRIPT), "--json"],
                env={**os.environ, **settings},
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for name, settings in variants[start : start + 2]
        }
        for name, process in running.items():
            out, err = process.communicate(timeout=600)
            assert process.returncode == 0, f"{name}: {err[-2000:]}"
            results[name] = json.loads(out)
    for name, fingerprints in results.items():
        diffs = ref.differences(fingerprints, computed, names=("with it", "in this process"))
        assert not diffs, f"with {name} the reference rollout changes:\n  " + "\n  ".join(diffs)
    assert any(n.startswith("OPENBLAS_CORETYPE=Prescott") for n in results)
