"""Variables: names, dimensions, supports."""

from __future__ import annotations

import pytest

from fgraph.categorical import Support
from fgraph.variables import DiscreteVariable, GaussianVariable


def test_gaussian_and_discrete_variables():
    x = GaussianVariable("x", 4)
    assert (x.name, x.dim, x.kind) == ("x", 4, "gaussian")
    k = DiscreteVariable("k", [50, 100, 150])
    assert isinstance(k.support, Support) and k.dim == 3 and k.kind == "discrete"
    assert GaussianVariable("x", 4) == x


@pytest.mark.parametrize("dim", [0, -1, 2.5, True])
def test_bad_dimension_names_the_variable(dim):
    with pytest.raises(ValueError, match=r"variable 'pos'"):
        GaussianVariable("pos", dim)


def test_bad_names():
    with pytest.raises(ValueError, match=r"non-empty string"):
        GaussianVariable("", 1)
    with pytest.raises(ValueError, match=r"appears more than once"):
        DiscreteVariable("k", [1, 1])
