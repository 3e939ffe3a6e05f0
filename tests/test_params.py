"""Parameter pytree, TOML files and validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt


def test_seed_file_is_the_default_set():
    p, tables = bcvt.read_parameter_file("data/seed.toml")
    assert p.to_dict() == bcvt.Params().to_dict()
    assert set(tables["sources"]) <= set(bcvt.PARAMETER_NAMES)


def test_params_are_a_differentiable_pytree():
    p = bcvt.Params()
    leaves = jax.tree_util.tree_leaves(p)
    assert all(leaf.dtype == jnp.float64 for leaf in leaves)
    g = jax.grad(lambda q: q.k_spring * q.r2**2)(p)
    assert float(g.k_spring) == pytest.approx(0.032**2)
    assert float(g.r2) == pytest.approx(2 * 24.07 * 0.032)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), p, p.replace(r2=0.03))
    r = jax.vmap(lambda q: q.r2)(stacked)
    np.testing.assert_allclose(r, [0.032, 0.03])


def test_toml_round_trip(tmp_path):
    p = bcvt.Params(k_spring=30.0, n_units=4, spring_deflection=[0, 0.1, 0.2],
                    spring_torque=[0, 2.0, 6.0])
    path = tmp_path / "p.toml"
    bcvt.save_params(path, p, fit={"iterations": 3})
    q, tables = bcvt.read_parameter_file(path)
    assert q.to_dict() == p.to_dict()
    assert tables["fit"]["iterations"] == 3


@pytest.mark.parametrize(
    "text, words",
    [
        ("k_sprng = 30.0", ["k_sprng", "k_spring"]),
        ("J_out = -0.1", ["J_out", "positive"]),
        ("c_spring = -1.0", ["c_spring", "negative"]),
        ("r2 = 0.3", ["r2", "shortest"]),
        ("r1 = 0.4", ["Grashof"]),
        ('k_spring = "stiff"', ["k_spring", "number"]),
        ("n_units = 2.5", ["n_units", "whole"]),
        ("n_units = 0", ["n_units"]),
        ("spring_deflection = [0.0, 0.1]", ["spring_torque"]),
    ],
)
def test_bad_values_are_refused_naming_the_key(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(f"[params]\n{text}\n")
    with pytest.raises(bcvt.ParameterError) as e:
        bcvt.read_parameter_file(path)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_unknown_table_and_bad_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[parms]\nr2 = 0.03\n")
    with pytest.raises(bcvt.ParameterError, match="unknown table"):
        bcvt.read_parameter_file(path)
    path.write_text("[params]\nr2 = \n")
    with pytest.raises(bcvt.ParameterError, match="not valid TOML"):
        bcvt.read_parameter_file(path)
    with pytest.raises(bcvt.ParameterError, match="not found"):
        bcvt.read_parameter_file(tmp_path / "missing.toml")


def test_replace_refuses_unknown_names():
    with pytest.raises(bcvt.ParameterError, match="k_spring"):
        bcvt.Params().replace(k_sprin=3.0)
