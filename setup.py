"""Package layout that pyproject.toml cannot express alone.

The three top-level packages are discovered; the top-level ``data/`` folder (scenario presets,
the GPS almanac, the default template database) ships inside the wheel as the package
``coopnav._data``, where :func:`coopnav.paths.data_path` finds it when there is no checkout.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["coopnav", "coopnav.*", "vision", "vision.*", "filters", "filters.*"]),
              "coopnav._data"],
    package_dir={"coopnav._data": "data"},
    package_data={"coopnav._data": ["**/*"]},
    exclude_package_data={"coopnav._data": ["**/__pycache__/*"]},
)
