"""Sample data shipped with branchfilter.

``sample_mask.png`` is drawn by ``scripts/make_sample_mask.py``: a synthetic tree on which every
stage of the filter removes something with the default parameters.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["sample_mask_path"]

SAMPLE_MASK = "sample_mask.png"


def sample_mask_path() -> Path:
    """Path of the shipped sample mask, a 360 x 640 8-bit grey PNG (0 background, 255 branch).

    Returns
    -------
    pathlib.Path
        The file inside the installed package.

    Raises
    ------
    FileNotFoundError
        If the package is not installed as plain files (a zip archive, for instance).
    """
    resource = files(__name__) / SAMPLE_MASK
    # Installed wheels and editable installs are plain folders, where files() gives a real Path;
    # only an import from a zip archive would not, and OpenCV could not open that anyway.
    if not isinstance(resource, Path) or not resource.is_file():
        raise FileNotFoundError(
            f"the sample mask is missing from the installed package: {resource}"
        )
    return resource
