"""FMI and SSP interop: FMU export, FmuBlock, SSP read/write.

Importing this package registers its file formats (``.ssp``, ``.ssd``) and the
``FMU`` and ``TypeCast`` block types with the topology loader, which imports no layer above it;
``meshflight.load`` and the CLI import this package first.  fmpy and lxml are
imported only when an FMU or an SSP file is actually used.
"""
from __future__ import annotations

from meshflight.topologies.loader import register_block_type, register_file_loader


def _load_ssp(path, overrides=None):
    from .ssp import load_ssp
    return load_ssp(path, overrides=overrides)


def _fmu_block_type():
    from .block import FmuBlock
    return FmuBlock


register_file_loader((".ssp", ".ssd"), _load_ssp)
register_block_type("FMU", _fmu_block_type)


def _typecast_type():
    from .typecast import TypeCast
    return TypeCast


register_block_type("TypeCast", _typecast_type)
