"""Per-message decoding (the reference path): rosbags typestores, mcap decoders, JSON.

Definitions embedded in the log are parsed per channel, lazily, so one unparsable schema
(e.g. a service-event type) does not stop other topics from being read. CDR and ROS 1
payloads are decoded by a rosbags typestore built from the embedded definition (or the
default store for logs that embed none); if rosbags cannot parse a definition, the
``mcap_ros2`` / ``mcap_ros1`` dynamic decoders are tried.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from dsreplay.readers.errors import DecodeError, UnsupportedEncodingError
from dsreplay.readers.raw import RawChannel

DecodeFn = Callable[[bytes], Any]

SUPPORTED_ENCODINGS = ("cdr", "ros1", "json")

_IDL_SEP = "=" * 80 + "\n"


def _types_from_schema(channel: RawChannel) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    text = channel.schema
    if channel.schema_encoding == "ros2idl":
        types: dict[str, Any] = {}
        if text.startswith(f"{_IDL_SEP}IDL: "):
            for part in text.split(_IDL_SEP)[1:]:
                _hdr, idl = part.split("\n", 1)
                types.update(get_types_from_idl(idl))
        else:
            types.update(get_types_from_idl(text))
        return types
    return dict(get_types_from_msg(text, channel.msgtype))


def _rosbags_decoder(channel: RawChannel) -> DecodeFn:
    from rosbags.typesys import Stores, get_typestore

    ros1 = channel.encoding == "ros1"
    if channel.schema and channel.schema_encoding in ("ros2msg", "ros2idl", "ros1msg", ""):
        types = _types_from_schema(channel)
        store = get_typestore(Stores.EMPTY)
        store.register(types)
        if channel.msgtype not in store.types:
            raise DecodeError(f"definition embedded for {channel.topic} does not define "
                              f"{channel.msgtype}")
    else:
        store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
        if channel.msgtype not in store.types:
            raise DecodeError(
                f"{channel.topic}: the log embeds no definition of {channel.msgtype} and it is "
                "not a standard ROS type; re-record with a recorder that stores message "
                "definitions (rosbag2 >= humble, MCAP)"
            )
    msgtype = channel.msgtype
    if ros1:
        deser1 = store.deserialize_ros1

        def decode1(data: bytes) -> Any:
            return deser1(data, msgtype)

        return decode1
    deser = store.deserialize_cdr

    def decode(data: bytes) -> Any:
        return deser(data, msgtype)

    return decode


def _mcap_decoder(channel: RawChannel) -> DecodeFn:
    from mcap.records import Schema

    schema = Schema(id=1, name=channel.msgtype, encoding=channel.schema_encoding,
                    data=channel.schema.encode())
    if channel.encoding == "ros1":
        from mcap_ros1.decoder import DecoderFactory as Ros1Factory

        fn1 = Ros1Factory().decoder_for("ros1", schema)
        if fn1 is None:
            raise DecodeError("mcap_ros1 has no decoder for this schema")
        return fn1
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    # mcap_ros2's bundled rosidl parser prints "Error processing ..." / "Error with: ..." to
    # stderr before it raises on a damaged schema: keep that off the user's terminal (the
    # raised error carries the reason) and out of dsreplay's one-line error.
    chatter = io.StringIO()
    try:
        with contextlib.redirect_stderr(chatter), contextlib.redirect_stdout(chatter):
            fn2 = Ros2Factory().decoder_for("cdr", schema)
    except Exception as exc:
        said = " ".join(chatter.getvalue().split())[:200]
        raise DecodeError(f"mcap_ros2 cannot parse the schema: {exc}"
                          + (f" ({said})" if said else "")) from None
    if fn2 is None:
        raise DecodeError("mcap_ros2 has no decoder for this schema")
    return fn2


def _ns(obj: Any) -> Any:
    if isinstance(obj, dict):
        return SimpleNamespace(**{str(k): _ns(v) for k, v in obj.items()})
    if isinstance(obj, list):
        return [_ns(v) for v in obj]
    return obj


def _json_decode(data: bytes) -> Any:
    return _ns(json.loads(data.decode("utf-8")))


def make_decoder(channel: RawChannel) -> tuple[DecodeFn, str]:
    """A function decoding one payload of ``channel`` and the name of its backend.

    Raises:
        UnsupportedEncodingError: the serialization is not cdr, ros1 or json.
        DecodeError: no usable message definition.
    """
    enc = channel.encoding
    if enc == "json":
        return _json_decode, "json"
    if enc not in ("cdr", "ros1"):
        raise UnsupportedEncodingError(
            f"{channel.topic}: serialization format {enc!r} is not supported; dsreplay reads "
            "cdr (ROS 2), ros1 and json messages. Convert the log (e.g. re-record it with "
            "rmw cdr) or pick another topic"
        )
    if channel.schema_encoding not in ("", "ros2msg", "ros2idl", "ros1msg"):
        raise UnsupportedEncodingError(
            f"{channel.topic}: schema encoding {channel.schema_encoding!r} cannot describe "
            f"{enc} messages; expected ros2msg, ros2idl or ros1msg"
        )
    try:
        return _rosbags_decoder(channel), "rosbags"
    except DecodeError:
        if not channel.schema:
            raise
        first = "rosbags could not use the definition"
    except Exception as err:  # rosbags raises TypesysError, parse errors, KeyError, ...
        first = f"rosbags: {type(err).__name__}: {str(err)[:200]}"
    try:
        return _mcap_decoder(channel), "mcap"
    except Exception as err:  # mcap_ros1/2 raise McapError subclasses, ValueError, ...
        second = f"mcap: {type(err).__name__}: {str(err)[:200]}"
    raise DecodeError(
        f"{channel.topic}: cannot parse the embedded definition of {channel.msgtype} "
        f"({first}; {second}); this topic cannot be decoded, choose another one"
    )


class DecoderCache:
    """Decoders per channel key, built once."""

    def __init__(self) -> None:
        self._cache: dict[int, tuple[DecodeFn, str] | Exception] = {}

    def get(self, channel: RawChannel) -> tuple[DecodeFn, str]:
        """Decoder for ``channel`` (raises the same error every time if there is none)."""
        hit = self._cache.get(channel.key)
        if hit is None:
            try:
                hit = make_decoder(channel)
            except (DecodeError, UnsupportedEncodingError) as err:
                hit = err
            self._cache[channel.key] = hit
        if isinstance(hit, Exception):
            raise hit
        return hit


__all__ = ["SUPPORTED_ENCODINGS", "DecodeFn", "DecoderCache", "make_decoder"]
