"""Load a file of scripts/ as a module (the scripts are not a package), for the tests of their functions."""
import importlib.util
from pathlib import Path


def load_script(name: str):
    """scripts/NAME.py as a module."""
    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
