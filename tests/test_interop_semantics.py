"""What the interoperability yardsticks are, measured against this project's master.

The third-party tools are compared with in-process loops (``tests/interop.py``);
these tests pin down how those loops relate to our master, so that every
tool's difference to our master is explained to the last bit.
"""
from __future__ import annotations

import pytest

from tests.interop import (SCENARIO, TOLERANCE, gauss_seidel_reference, jacobi_reference, master_trajectory,
                           max_differences, record, sequential_reference)


def test_our_jacobi_master_has_the_tools_jacobi_semantics_exactly(interop_master):
    """Like the tools, our master exchanges once during initialisation: u_0 = g(x_0, r_0)."""
    ours = master_trajectory(interop_master["jacobi"])
    diff = max_differences(ours, jacobi_reference())
    record("our master (jacobi) vs the tools' Jacobi semantics", **diff)
    assert max(diff.values()) < TOLERANCE
    phi0, p0 = SCENARIO.x0
    assert ours[0, 2] == pytest.approx(-4.0 * phi0 - 2.0 * p0 + 4.0 * SCENARIO.command(0.0), abs=1e-15)


def test_our_gauss_seidel_master_reads_the_controller_before_its_step(interop_master):
    """u_k = g_k(x_k, r_k), read before the controller's doStep; the container's sequential
    scheme reads g_{k+1}(x_k, r_k) after it, which is all that separates the two."""
    ours = master_trajectory(interop_master["gauss-seidel"])
    assert max(max_differences(ours, gauss_seidel_reference()).values()) < TOLERANCE
    diff = max_differences(ours, sequential_reference())
    record("our master (gauss-seidel) vs the container's sequential semantics", **diff,
           cause="u_k = g_k(x_k, r_k) read before the controller's doStep instead of g_{k+1}(x_k, r_k)")
    assert diff == pytest.approx(max_differences(gauss_seidel_reference(), sequential_reference()), abs=TOLERANCE)
