"""testbench: FMI co-simulation and HIL testbench for underactuated legged robots.

Time on the bus is integer nanoseconds; signal values are float64 in SI units
(rad, rad/s, N·m, m) unless a component's docstring says otherwise.

The master's public names are in ``__all__``; each is imported on first use (so
``import testbench`` and ``testbench --help`` load no numerical library). A system in a few
lines (README, "From Python"; tests/test_api.py runs it)::

    from testbench import Algorithm, FmuComponent, RunInfo, System, run
    vdp = FmuComponent("vdp", "VanDerPol.fmu", {"mu": 1.0})
    system = System([vdp], [])
    res = run(Algorithm(system, 1_000_000), 20_000, RunInfo("vdp", 1_000_000, 20 * 10**9))
    res.recorder["vdp.x0"]
"""

__version__ = "0.1.0"

_PUBLIC = {
    "Component": "component", "FunctionComponent": "component",
    "System": "system", "Algorithm": "algorithm", "run": "runner", "RunResult": "runner",
    "FmuComponent": "fmu", "Event": "observer", "RunInfo": "observer", "Recorder": "observer",
    "Assembly": "assembly", "run_metadata": "assembly", "Rig": "rig",
    "ControllerContext": "registry",
    "register_controller": ("registry", "register"), "resolve_controller": ("registry", "resolve"),
    "load_scenario": "scenario", "load_general": "general", "InputError": "errors",
    "Problem": "errors", "BenchError": "errors", "ComponentError": "errors",
    "McapLogger": "log.mcap_log", "read_log": "log.logread",
}
__all__ = sorted(_PUBLIC) + ["__version__"]


def __getattr__(name: str):
    where = _PUBLIC.get(name)
    if where is None:
        raise AttributeError(f"module 'testbench' has no attribute {name!r}")
    module, attr = where if isinstance(where, tuple) else (where, name)
    import importlib

    value = getattr(importlib.import_module(f"{__name__}.{module}"), attr)
    globals()[name] = value
    return value
