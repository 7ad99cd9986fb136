"""File input and output for all of ntdm: the bottom layer, importing no other ntdm package.

- :mod:`ntdm.io.files`: atomic writes (``atomic_write``, ``atomic_directory``, ``write_text``,
  ``write_json``, ``write_png``), mask PNGs, and readers of torch files that name the file when it is corrupt
  (``load_torch_file``, ``load_state``, ``CorruptFileError``).
- :mod:`ntdm.io.tensors`: the one way a tensor leaves torch (``to_numpy``, ``to_list``: detached,
  on the CPU), for every tensor that goes to numpy, OpenCV, trimesh, JSON or a file.
- :mod:`ntdm.io.mesh`: the one triangle-mesh reader and writer (``load_mesh``, ``save_mesh``;
  .off/.obj/.ply/.stl) and the CAD folder layouts (``find_cad_categories``, ``list_mesh_files``,
  ``read_cad_subtypes``).

Separate modules for unrelated concerns (byte-safe writing, mesh parsing, leaving the device);
only the mesh module needs trimesh.
"""
from ntdm.io.files import (
                           CorruptFileError,
                           atomic_directory,
                           atomic_write,
                           load_state,
                           load_torch_file,
                           read_mask_png,
                           replace_atomically,
                           write_json,
                           write_png,
                           write_text,
)
from ntdm.io.mesh import (
    CAD_ROLES,
    MESH_SUFFIXES,
    SUBTYPES_FILE,
    find_cad_categories,
    list_mesh_files,
    load_mesh,
    read_cad_subtypes,
    save_mesh,
)
from ntdm.io.tensors import to_list, to_numpy

__all__ = ["CAD_ROLES", "MESH_SUFFIXES", "SUBTYPES_FILE", "CorruptFileError", "atomic_directory", "atomic_write",
           "find_cad_categories", "list_mesh_files", "load_mesh", "load_state", "load_torch_file", "read_cad_subtypes",
           "read_mask_png", "replace_atomically", "save_mesh", "to_list", "to_numpy", "write_json", "write_png",
           "write_text"]
