"""Detectors, one class per file named as the class in snake_case (OpenCOOD's core_method rule).

Every module in this folder is imported here so that its ``@MODELS.register()`` runs.
"""
import importlib
import pkgutil

for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")
