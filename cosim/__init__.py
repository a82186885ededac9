"""cosim: co-simulation of multi-agent containment control.

Library API (the CLI is a thin layer over it)::

    from cosim.scenario import load_scenario
    from cosim.inprocess import run_inprocess
    s = load_scenario("examples/paper_observer.toml")
    result = run_inprocess(s, out="logs/observer.mcap")
"""

__version__ = "0.1.0"
