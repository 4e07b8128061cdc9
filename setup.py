"""Installs the MVSDet mmdet3d plugin: ``import mvsdet`` registers every module."""
from setuptools import find_packages, setup

setup(
    name='mvsdet',
    version='0.1.0',
    description='MVSDet: multi-view indoor 3D object detection via efficient plane sweeps '
                '(an OpenMMLab / mmdet3d plugin)',
    python_requires='>=3.10',
    packages=['mvsdet'] + ['mvsdet.' + p for p in find_packages('projects/mvsdet')],
    package_dir={'mvsdet': 'projects/mvsdet'},
    # The stack is pinned in requirements/*.txt and installed in order by `make setup`
    # (mmcv must be built with ops against an importable torch).
    install_requires=[],
)
