"""DBC -> vectorised decode plans; decode a frames table into per-message tables (cantools-exact)."""

from pipeline.dbc.decode import (
    DecodeResult,
    MessageCounts,
    MessageTable,
    decode_frames,
    summary_dict,
)
from pipeline.dbc.dialects import Normalised, normalise_dbc
from pipeline.dbc.ids import EXT_FLAG, j1939_pgn
from pipeline.dbc.load import (
    ALL_BUSES,
    BusDbcs,
    DbcError,
    LoadedDbc,
    describe_dbc,
    load_dbc,
    load_dbcs,
    parse_dbc_spec,
)
from pipeline.dbc.plan import MessagePlan, SignalPlan, compile_message
from pipeline.dbc.write import message_arrow_table, write_messages

__all__ = [
    "ALL_BUSES",
    "BusDbcs",
    "DbcError",
    "DecodeResult",
    "EXT_FLAG",
    "LoadedDbc",
    "MessageCounts",
    "MessagePlan",
    "MessageTable",
    "Normalised",
    "SignalPlan",
    "compile_message",
    "decode_frames",
    "describe_dbc",
    "j1939_pgn",
    "load_dbc",
    "load_dbcs",
    "message_arrow_table",
    "normalise_dbc",
    "parse_dbc_spec",
    "summary_dict",
    "write_messages",
]
