"""The installation itself: the miscompiling jax 0.10.2 must never be the one installed."""

from importlib import metadata

import jax
import jaxlib


def test_jax_is_not_the_miscompiling_release():
    # jax-ml/jax#39103: 0.10.2 miscompiles on CPU; pyproject excludes it.
    assert jax.__version__ != "0.10.2"
    assert jaxlib.__version__ != "0.10.2"


def test_console_script_is_installed():
    scripts = {ep.name: ep.value for ep in metadata.entry_points(group="console_scripts")}
    assert scripts.get("sphere-md") == "sphere_md.cli:main"
