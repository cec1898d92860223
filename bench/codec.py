"""Part 1d: encode + decode of one VehicleState, msgspec vs json vs pickle (timeit, best of N)."""

from __future__ import annotations

import json
import pickle
import timeit
from collections.abc import Callable
from dataclasses import dataclass

import msgspec

from zfleet.middleware.fleet.messages import VehicleState

from .payload import sample_state


@dataclass
class CodecResult:
    name: str
    encode_us: float
    decode_us: float
    size: int

    @property
    def total_us(self) -> float:
        return self.encode_us + self.decode_us


def _best(fn: Callable[[], object], number: int, repeat: int) -> float:
    """Best per-call time in microseconds (the least disturbed of ``repeat`` runs)."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def _json_decode(s: bytes) -> VehicleState:
    d = json.loads(s)
    for f in ("position", "velocity", "euler", "omega", "x"):
        d[f] = tuple(d[f])
    return VehicleState(**d)


def run(number: int = 20_000, repeat: int = 5) -> list[CodecResult]:
    """Round trips of :func:`bench.payload.sample_state` through each codec, typed back."""
    msg = sample_state(42)
    mp_enc, mp_dec = msgspec.msgpack.Encoder(), msgspec.msgpack.Decoder(VehicleState)
    js_enc, js_dec = msgspec.json.Encoder(), msgspec.json.Decoder(VehicleState)
    codecs: list[tuple[str, Callable[[VehicleState], bytes], Callable[[bytes], object]]] = [
        ("msgspec.msgpack (wire)", mp_enc.encode, mp_dec.decode),
        ("msgspec.json", js_enc.encode, js_dec.decode),
        ("json (stdlib)", lambda m: json.dumps(msgspec.structs.asdict(m)).encode(), _json_decode),
        ("pickle (protocol 5)", lambda m: pickle.dumps(m, protocol=5), pickle.loads),
    ]
    out = []
    for name, enc, dec in codecs:
        data = enc(msg)
        assert dec(data) == msg, name  # every codec must round-trip exactly
        out.append(
            CodecResult(
                name,
                _best(lambda e=enc: e(msg), number, repeat),
                _best(lambda d=dec, b=data: d(b), number, repeat),
                len(data),
            )
        )
    return out
