"""run_distributed takes one options object (DistributedOptions); options that do not fit together are a
named OptionsError before any process starts."""

from __future__ import annotations

import ast
import inspect

import pytest

from runtime_helpers import EXAMPLES


@pytest.fixture(scope="module")
def short():
    from cosim.scenario import load_scenario

    return load_scenario(EXAMPLES / "paper_observer.toml").with_overrides(t_end=0.01)


@pytest.mark.parametrize("opts,match", [
    (dict(topology="ring"), "topology 'ring': use 'hub' or 'mesh'"),
    (dict(topology="mesh", external=True), "the mesh topology is for launched runs"),
    (dict(mesh_link="pipe"), "mesh_link 'pipe': use 'tcp' or 'unixsock'"),
    (dict(user="alice"), "needs both a user name and a password"),
    (dict(window=8, ack_every=16), "ack_every 16 must not exceed the window 8"),
])
def test_bad_options_are_named_before_anything_starts(short, opts, match):
    from cosim.errors import CosimError
    from cosim.runtime.execution import DistributedOptions, OptionsError, run_distributed

    started = []
    o = DistributedOptions(progress=False, on_listening=started.append, **opts)
    with pytest.raises(OptionsError, match=match) as info:
        run_distributed(short, o)
    assert isinstance(info.value, CosimError) and isinstance(info.value, ValueError)
    assert not started  # the hub never opened


def test_keyword_overrides_replace_single_fields(short):
    from cosim.runtime.execution import DistributedOptions, OptionsError, run_distributed

    base = DistributedOptions(progress=False, topology="hub")
    with pytest.raises(OptionsError, match="topology 'star'"):
        run_distributed(short, base, topology="star")
    assert base.topology == "hub"  # the caller's options are not changed
    with pytest.raises(TypeError):
        run_distributed(short, base, no_such_option=1)


def test_no_function_of_the_execution_is_long():
    """The execution is a sequence of small steps (issue 12: it was one 238-line function)."""
    from cosim.runtime import execution

    tree = ast.parse(inspect.getsource(execution))
    long = {n.name: n.end_lineno - n.lineno + 1 for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef) and n.end_lineno - n.lineno + 1 > 60}
    assert not long, long
