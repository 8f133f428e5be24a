"""Maps the three code folders to ``topotraj.toolkit``, ``topotraj.models`` and ``topotraj.cli``
(and the JSON Schemas to ``topotraj.schemas``).

Everything else lives in pyproject.toml; this file only exists because the sub-package list
under a ``package-dir`` mapping is easiest to derive with ``find_packages``, and because the
BEV kernel is a C extension.
"""

from setuptools import Extension, find_packages, setup

FOLDERS = ("toolkit", "models", "cli", "schemas")

packages = []
package_dir = {}
for folder in FOLDERS:
    packages.append(f"topotraj.{folder}")
    package_dir[f"topotraj.{folder}"] = folder
    for sub in find_packages(folder):
        packages.append(f"topotraj.{folder}.{sub}")

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={
        "topotraj.toolkit": ["py.typed"],
        # topotraj click's page and the vendored Leaflet (no CDN at run time)
        "topotraj.toolkit.click": ["static/*.html", "static/*.js", "static/*.css", "static/leaflet/*", "static/leaflet/images/*"],
        # the shipped models (--model pretrained:NAME): weights-only checkpoint, run.json, config.toml, card
        "topotraj.models": ["py.typed", "configs/*.toml", "pretrained/*/*"],
        "topotraj.cli": ["py.typed"],
        "topotraj.schemas": ["*.json", "foxglove/*.json", "foxglove/README.md"],
    },
    # The BEV rasteriser's C kernel (plain C API, no numpy headers, so no build-time deps). It is
    # optional: without a compiler the install still succeeds and bev falls back to numpy (~5x
    # slower); tests/test_bev.py::test_compiled_kernel_is_active then reports the missing build.
    ext_modules=[
        Extension("topotraj.toolkit.bev._kernel", ["toolkit/bev/_kernel.c"], optional=True),
    ],
)
