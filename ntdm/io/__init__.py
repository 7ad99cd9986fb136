"""File input and output for all of ntdm: the bottom layer, importing no other ntdm package.

- :mod:`ntdm.io.files`: atomic writes (``atomic_write``, ``write_text``, ``write_json``,
  ``write_png``), mask PNGs, and readers of torch files that name the file when it is corrupt
  (``load_torch_file``, ``load_state``, ``CorruptFileError``).
- :mod:`ntdm.io.mesh`: the one triangle-mesh reader and writer (``load_mesh``, ``save_mesh``;
  .off/.obj/.ply/.stl) and the CAD folder layouts (``find_cad_categories``, ``list_mesh_files``).

Two modules rather than one file: together they are about 370 lines of two unrelated concerns
(byte-safe writing vs. mesh parsing), and only the second needs trimesh.
"""
from ntdm.io.files import (
                           CorruptFileError,
                           atomic_write,
                           load_state,
                           load_torch_file,
                           read_mask_png,
                           replace_atomically,
                           write_json,
                           write_png,
                           write_text,
)
from ntdm.io.mesh import MESH_SUFFIXES, find_cad_categories, list_mesh_files, load_mesh, save_mesh

__all__ = ["MESH_SUFFIXES", "CorruptFileError", "atomic_write", "find_cad_categories", "list_mesh_files",
           "load_mesh", "load_state", "load_torch_file", "read_mask_png", "replace_atomically", "save_mesh",
           "write_json", "write_png", "write_text"]
