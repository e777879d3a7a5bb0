"""Every program the package compiles multiplies float32 at full precision, whatever the
user's JAX configuration (`coopjax.precision`): read from the programs as they were lowered
for the compiler (``jax_dump_ir_to``), not from a flag of ours.

On a CPU full precision is what JAX computes anyway, so the programs' numbers do not move;
what these tests guard is the attribute every ``dot_general`` carries, which is what a GPU
honours (its default float32 product is TF32).  The runs reuse the shapes of the CLI tests of
their program family (tests/conftest.py), so they compile nothing new.
"""

from __future__ import annotations

import contextlib
import json

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import precision

#: A user's own setting the package must not inherit (the lowest JAX offers).
USERS_SETTING = "bfloat16"


@contextlib.contextmanager
def lowered_programs(tmp_path):
    """Collects the StableHLO of every program compiled inside (a persistent-cache hit
    included: JAX writes the module before it looks the program up) under the user's setting
    `USERS_SETTING`; yields the list, filled on exit."""
    folder = tmp_path / "ir"
    found: list[str] = []
    jax.config.update("jax_dump_ir_to", str(folder))
    try:
        with jax.default_matmul_precision(USERS_SETTING):
            yield found
    finally:
        jax.config.update("jax_dump_ir_to", "")
    found += [p.read_text() for p in sorted(folder.glob("*compile.mlir"))]


def assert_full_precision(modules: list[str], at_least: int):
    products = [(i, p) for i, m in enumerate(modules) for p in precision.dot_precisions(m)]
    assert len([m for m in modules if precision.dot_precisions(m)]) >= at_least, \
        f"{len(modules)} programs lowered, too few with matrix products"
    wrong = sorted({p for _, p in products if p != "HIGHEST"})
    assert not wrong, f"{len(wrong)} kinds of product below full precision: {wrong}"


def test_dot_precisions_reads_each_product_of_a_lowered_program():
    f = lambda a, b: (a @ b, jnp.einsum("ij,jk->ik", a, b))  # noqa: E731
    a = jnp.ones((3, 3), jnp.float32)
    with jax.default_matmul_precision(USERS_SETTING):
        plain = jax.jit(f).lower(a, a).as_text()
        ours = precision.jit(f).lower(a, a).as_text()
    assert precision.dot_precisions(plain) == ["DEFAULT"] * 2  # bfloat16 lowers to the DEFAULT attribute
    assert precision.dot_precisions(ours) == ["HIGHEST"] * 2
    assert precision.lowered_precision(precision.jit(f).lower(a, a)) == "HIGHEST"
    assert precision.dot_precisions("%0 = stablehlo.add %a, %b") == []
    np.testing.assert_array_equal(precision.jit(f)(a, a)[0], f(a, a)[0])  # the same numbers on a CPU


def test_montecarlo_programs_multiply_at_full_precision(tmp_path):
    """The Monte Carlo's chunk programs and its running sums (the shapes of test_cli's
    Monte Carlo), called through the library, not the command line."""
    from coopjax import montecarlo

    with lowered_programs(tmp_path) as modules:
        summary = montecarlo.main_job(3, 4, 6.0, "sigma_500", ("without", "with"), np.float64, tmp_path / "mc",
                                      progress=False)
    assert summary["matmul_precision"] == "highest" and summary["dtype"] == "float64"
    assert json.loads((tmp_path / "mc" / "manifest.json").read_text())["matmul_precision"] == "highest"
    assert_full_precision(modules, at_least=2)


def test_tune_programs_multiply_at_full_precision(tmp_path):
    """The tuner's forward, reverse-mode and validation programs (test_cli's small run)."""
    from coopjax import cli, tuning
    from test_cli import TUNE_SMALL

    config = cli.tune_config(cli.build_parser().parse_args(["tune", *TUNE_SMALL, "--out", str(tmp_path)]), "float64")
    with lowered_programs(tmp_path) as modules:
        tuning.tune(config, tmp_path / "run", progress=False)
    assert "matrix products at highest precision" in (tmp_path / "run" / "summary.md").read_text()
    assert_full_precision(modules, at_least=2)
