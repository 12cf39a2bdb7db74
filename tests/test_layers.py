"""The package's import graph (read with ast, nothing imported): layers in order, no cycles, no hidden imports.

The layers are the architecture of the README's layout section: a module may import its own layer and the ones
below, never one above.  A new module must be placed in LAYERS (the test names it otherwise).
"""

import ast
import os
import pathlib
import subprocess
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "sphere_md"

LAYERS = [
    # 0 foundations: pytrees, kernels, single-value checks, the cache, analysis of bare point sets
    {"_pytree", "_version", "backend", "inputs", "compile_cache", "defects", "records", "series", "plots",
     "contact_laws", "compile_options", "program_store", "atomic"},
    # 1 the geometry
    {"surfaces", "surfaces.base", "surfaces.sphere_geometry", "surfaces.sphere", "surfaces.strip", "surfaces.full_sphere"},
    # 2 model data and files
    {"params", "state", "space", "io"},
    # 3 laws, walls, observables, placement, the model's validation
    {"rotation", "ablations", "laws", "boundaries", "observables", "energy", "initial", "validation"},
    # 4 pair loops and their lists
    {"pair_loops", "neighbors", "neighbors.constants", "neighbors.compaction", "neighbors.cells", "neighbors.tables",
     "neighbors.verlet_list", "neighbors.allocation", "neighbors.pair_loop", "pair_gradient", "capacities",
     "pair_sources"},
    # 5 the force model
    {"forces"},
    # 6 integrators
    {"integrators", "integrators.base", "integrators.gear", "integrators.verlet"},
    # 7 the run driver
    {"run_config", "driver", "run_loop", "simulation", "checkpoint"},
    # 8 ensembles, sensitivity, trajectories, analysis
    {"member_states", "ensembles", "sweeps", "objectives", "sensitivity", "fd_reference", "gradient_error", "shadowing",
     "calibration", "trajectory", "analysis", "analysis.geometry", "analysis.dynamics", "analysis.structure",
     "analysis.files"},
    # 9 the studies behind sphere-md reproduce
    {"studies", "studies.statistics", "studies.plan", "studies.judge", "studies.claims", "studies.specs",
     "studies.mechanism_verdict", "studies.collision", "studies.mechanism", "studies.checks",
     "studies.ablation_checks", "studies.pool", "studies.runner", "studies.evaluate", "studies.report", "studies.reproduce"},
    # 10 the command line and the package's front door
    {"cli", "cli.options", "cli.interrupts", "cli.info", "cli.run", "cli.sweep", "cli.sensitivity", "cli.export",
     "cli.reproduce",
     "__main__", ""},
]
LAYER_OF = {name: k for k, layer in enumerate(LAYERS) for name in layer}


def _modules():
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _target(name: str) -> str | None:
    """The package module an import of ``name`` (dotted, absolute) loads, or None outside the package."""
    if name != "sphere_md" and not name.startswith("sphere_md."):
        return None
    name = name[len("sphere_md."):] if name != "sphere_md" else ""
    while name not in MODULES:
        name = name.rsplit(".", 1)[0] if "." in name else ""
    return name


def _imports(module: str):
    """(target module, line, at top level) of every import of a package module in ``module``."""
    tree = ast.parse(MODULES[module].read_text())
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # "from sphere_md import neighbors" loads the submodule; "from sphere_md.x import f", module x
            names = [f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}"[len("sphere_md."):] in MODULES
                     else node.module for alias in node.names]
        for name in names:
            target = _target(name)
            if target is not None and target != module:
                yield target, node.lineno, id(node) in top


def test_every_module_has_a_layer():
    assert sorted(set(MODULES) - set(LAYER_OF)) == [], "place the new modules in LAYERS"


def test_no_function_local_imports_of_the_package():
    hidden = [f"sphere_md.{m or '__init__'}:{line} imports sphere_md.{t}" for m in MODULES
              for t, line, at_top in _imports(m) if not at_top]
    assert hidden == []


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module):
    upward = [f"line {line}: sphere_md.{target} (layer {LAYER_OF[target]})" for target, line, _ in _imports(module)
              if LAYER_OF[target] > LAYER_OF[module]]
    assert upward == [], f"sphere_md.{module} (layer {LAYER_OF[module]}) imports a higher layer"


def test_no_import_cycles():
    graph = {m: {t for t, _, _ in _imports(m)} for m in MODULES}
    state = {}

    def visit(module, path):
        state[module] = "open"
        for target in sorted(graph[module]):
            if state.get(target) == "open":
                raise AssertionError("import cycle: " + " -> ".join(path + [module, target]))
            if target not in state:
                visit(target, path + [module])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [])


def test_the_checks_can_fail():
    """The graph walker sees a function-local import and an upward one (a test of the test on a synthetic file)."""
    source = "from sphere_md.forces import interactions\n\ndef f():\n    from sphere_md.cli import main\n"
    tree = ast.parse(source)
    top = {id(node) for node in tree.body}
    found = [(_target(n.module), id(n) in top) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert found == [("forces", True), ("cli", False)]
    assert LAYER_OF["cli"] > LAYER_OF["forces"]


def _dynamic_imports(module: str):
    """(target module, line) of every ``importlib.import_module("sphere_md....")`` with a literal name in
    ``module``: the lazy loads (the CLI's studies) are edges of the graph too."""
    tree = ast.parse(MODULES[module].read_text())
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"
                and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            target = _target(node.args[0].value)
            if target is not None:
                yield target, node.lineno


def test_dynamic_imports_go_down_the_layers_too():
    found = {(m, t) for m in MODULES for t, _ in _dynamic_imports(m)}
    assert ("cli.reproduce", "studies.reproduce") in found and ("cli.reproduce", "studies.report") in found
    upward = [f"sphere_md.{m} -> sphere_md.{t}" for m, t in found if LAYER_OF[t] > LAYER_OF[m]]
    assert upward == []


def test_building_the_command_line_loads_no_study_machinery():
    """The parser of every command is built without the studies (scipy.stats, matplotlib: 1.5 s of each start),
    which `sphere-md reproduce` loads when it runs (sphere_md/cli/reproduce.py)."""
    heavy = ("scipy.stats", "matplotlib", "sphere_md.studies.reproduce", "sphere_md.studies.report")
    code = ("import sys; from sphere_md.cli import build_parser; build_parser(); "
            f"print([m for m in {heavy!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.stdout.strip() == "[]", out.stdout
