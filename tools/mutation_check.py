"""A fast, curated mutation check of the maths and the hardware guards.

    nice python tools/mutation_check.py [--only NAME,...]

Each mutant is one realistic bug (a review found the first seven uncaught or
caught only by a slow closed-loop test). The script copies the package
to a temporary folder, applies one mutant there, and runs the fast tests that cover
the mutated function against that copy (``-x``: the first failure kills it). It
prints one line per mutant and the kill rate; the exit status is 1 if a mutant
survives. The complete, generated run over the same files is ``mutmut run``
(configured in pyproject ``[tool.mutmut]``; README, Development).
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

LCM_FAST = "not (adapter_moves or noisy_bus or stale_status_goes or end_to_end or deadline)"
LAWS_FAST = "not (tanh_sta or sign_sta or sta_fails)"

#: name: (file, original text, mutated text, tests to run: [pytest args]).
MUTANTS = {
    # --- the four a review found uncaught
    "sta_integral_gain_k_r_not_half": (
        "stap_drake/numerics/core.py",
        "+ 0.5 * k_r * z[j]",
        "+ k_r * z[j]",
        ["tests/test_kernel.py"],
    ),
    "braking_bound_from_the_wrong_side": (
        "stap_drake/numerics/shaping.py",
        "hi = max(_upper_acceleration(d_hi, qdot,",
        "hi = max(_upper_acceleration(d_lo, qdot,",
        ["tests/test_limit_safety.py", "-k", "not real_planner"],
    ),
    "check_status_accepts_an_equal_time_stamp": (
        "stap_drake/hardware/lcm/status.py",
        "msg.utime <= last_utime",
        "msg.utime < last_utime",
        ["tests/test_lcm_hardware.py", "-k", LCM_FAST],
    ),
    "status_gate_resyncs_on_the_first_message": (
        "stap_drake/hardware/lcm/status.py",
        "if w[self._RESYNC_UTIME] >= 0 and msg.utime > w[self._RESYNC_UTIME]:",
        "if True:",
        ["tests/test_lcm_hardware.py", "-k", LCM_FAST],
    ),
    # --- the three only a slow closed-loop test caught
    "joint_limit_weights_forced_off": (
        "stap_drake/numerics/core.py",
        "if flags[F_JOINT_LIMIT_WEIGHTING]:",
        "if False:",
        ["tests/test_plan_formula.py"],
    ),
    "avoidance_priority_forced_to_zero": (
        "stap_drake/numerics/core.py",
        "beta = null_term + (1.0 - gamma) * _dls_apply(",
        "beta = null_term + (1.0 - 0.0) * _dls_apply(",
        ["tests/test_kernel.py"],
    ),
    "target_feed_forward_dropped": (
        "stap_drake/numerics/core.py",
        "eta_d * S[i] * (xdot_t[i] - jq)",
        "eta_d * S[i] * (0.0 - jq)",
        ["tests/test_plan_formula.py"],
    ),
    # --- more realistic bugs in the same code
    "dls_damping_dropped": (
        "stap_drake/numerics/linalg.py",
        "A[i, i] += lambda_sq[i]",
        "A[i, i] += 0.0 * lambda_sq[i]",
        ["tests/test_laws.py", "-k", LAWS_FAST],
    ),
    "null_space_damping_sign": (
        "stap_drake/numerics/core.py",
        "null_term = eta_d * (v_null - qdot)",
        "null_term = eta_d * (v_null + qdot)",
        ["tests/test_plan_formula.py"],
    ),
    "joint_limit_gradient_signed": (
        "stap_drake/numerics/linalg.py",
        "penalty = min(abs(grad), 1e6)",
        "penalty = min(grad, 1e6)",
        ["tests/test_laws.py", "-k", LAWS_FAST],
    ),
    "soft_saturate_slope_halved": (
        "stap_drake/numerics/shaping.py",
        "t = math.tanh((x - mid) / half)",
        "t = math.tanh((x - mid) / (2.0 * half))",
        ["tests/test_laws.py", "-k", LAWS_FAST],
    ),
    "s_function_without_eta_d": (
        "stap_drake/numerics/laws.py",
        "return s / (eta_d * (s + epsilon))",
        "return s / (s + epsilon)",
        ["tests/test_laws.py", "-k", LAWS_FAST],
    ),
    "braking_distance_without_factor_two": (
        "stap_drake/numerics/shaping.py",
        "math.sqrt(ad * ad + 2.0 * BRAKE_FRACTION * a_max * d)",
        "math.sqrt(ad * ad + 4.0 * BRAKE_FRACTION * a_max * d)",
        ["tests/test_limit_safety.py", "-k", "not real_planner"],
    ),
    "braking_curve_regained_with_the_lag": (
        "stap_drake/numerics/shaping.py",
        "if gap >= 0.0 else gap / period",
        "if gap >= 0.0 else gap / max(tau, period)",
        ["tests/test_limit_safety.py", "-k", "not real_planner"],
    ),
    "variable_damping_threshold_not_squared": (
        "stap_drake/numerics/linalg.py",
        "ratio = sigma_sq / (sigma_threshold * sigma_threshold)",
        "ratio = sigma_sq / sigma_threshold",
        ["tests/test_laws.py", "-k", "variable"],
    ),
    "planner_hold_keeps_the_velocity": (
        "stap_drake/planner/system.py",
        "        state.get_mutable_discrete_state(self._qdot_d).set_value(np.zeros(s))\n",
        "",
        ["tests/test_planner_structure.py", "-k", "holds"],
    ),
}


def _run(name, spec, venv_python):
    path, old, new, tests = spec
    with tempfile.TemporaryDirectory(prefix="stap_mut_") as tmp:
        root = Path(tmp)
        for d in ("stap_drake", "tests", "urdf", "diagrams"):
            shutil.copytree(REPO / d, root / d, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy(REPO / "pyproject.toml", root / "pyproject.toml")
        src = (root / path).read_text()
        if src.count(old) != 1:
            return "not applicable (the code changed: update the mutant)", 0.0
        (root / path).write_text(src.replace(old, new))
        env = dict(os.environ, PYTHONPATH=str(root), HYPOTHESIS_PROFILE="mutation")
        t0 = time.perf_counter()
        proc = subprocess.run(
            [venv_python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
            cwd=root,
            env=env,
            capture_output=True,
            text=True,
        )
        dt = time.perf_counter() - t0
    if proc.returncode == 1:
        failed = [ln for ln in proc.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
        return f"killed by {failed[0].split(' ')[1] if failed else '?'}", dt
    if proc.returncode == 0:
        return "SURVIVED", dt
    return f"error (pytest exit {proc.returncode}): {proc.stdout[-300:]}", dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--only", default=None, help="comma-separated mutant names")
    a = ap.parse_args(argv)
    names = a.only.split(",") if a.only else list(MUTANTS)
    results = {}
    for name in names:
        results[name], dt = _run(name, MUTANTS[name], sys.executable)
        print(f"{name}: {results[name]} ({dt:.0f} s)", flush=True)
    killed = sum(r.startswith("killed") for r in results.values())
    print(f"kill rate: {killed}/{len(results)}")
    return 0 if killed == len(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
