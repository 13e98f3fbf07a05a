import math
from dataclasses import dataclass

import numpy as np
import pytest

from mpc4wis.errors import (
    BusFaultError,
    ConfigurationError,
    InfeasibleProblemError,
    Mpc4wisError,
    SolverError,
    check_fields,
    check_non_negative,
    check_positive,
)


@pytest.mark.parametrize(
    "cls", [ConfigurationError, InfeasibleProblemError, SolverError, BusFaultError]
)
def test_every_error_is_an_mpc4wis_error(cls):
    assert issubclass(cls, Mpc4wisError)


def test_configuration_errors_are_value_errors():
    assert issubclass(ConfigurationError, ValueError)


@pytest.mark.parametrize(
    "value", [1, 0.5, 1e-300, 1e300, np.float64(0.2), np.float32(0.2), np.int64(3)]
)
def test_check_positive_accepts_and_returns_floats(value):
    out = check_positive(value, "x")
    assert out == value and isinstance(out, float)


@pytest.mark.parametrize(
    "value", [0, 0.0, -1.0, math.nan, math.inf, -math.inf, "1", None, True, np.bool_(True)]
)
def test_check_positive_names_the_field(value):
    with pytest.raises(ConfigurationError, match=r"^speed_m_s: must be a positive finite number"):
        check_positive(value, "speed_m_s")


@pytest.mark.parametrize("value", [0, 0.0, 2.5])
def test_check_non_negative_accepts_zero(value):
    assert check_non_negative(value, "x") == value


@pytest.mark.parametrize("value", [-1e-12, math.nan, math.inf, "0", None, False, np.float64(-1)])
def test_check_non_negative_refuses(value):
    with pytest.raises(ConfigurationError, match=r"^gap: must be a finite number >= 0"):
        check_non_negative(value, "gap")


@dataclass(frozen=True)
class _Settings:
    period_s: float = 0.1
    margin_m: float = 0.0
    limit: float | None = None


def test_check_fields_checks_each_kind_with_prefix_and_optional():
    check_fields(_Settings(), positive=("period_s",), non_negative=("margin_m",))
    check_fields(_Settings(), positive=("limit",), optional=True)
    with pytest.raises(ConfigurationError, match=r"^\[can\]\.period_s: must be a positive"):
        check_fields(_Settings(period_s=0.0), positive=("period_s",), prefix="[can].")
    with pytest.raises(ConfigurationError, match="margin_m"):
        check_fields(_Settings(margin_m=-1.0), non_negative=("margin_m",))
    with pytest.raises(ConfigurationError, match="limit"):
        check_fields(_Settings(), positive=("limit",))
