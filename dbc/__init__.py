"""The prototype's CAN database (one DBC file, the single definition of the bus)."""

from pathlib import Path

DBC_PATH = Path(__file__).with_name("quadgw.dbc")

__all__ = ["DBC_PATH"]
