"""Generic readers for scripts/fingerprint.py: what the `parksim` CLI writes (MCAP episodes, ``.npz``,
CSV, torch checkpoints), read with generic libraries only (never datagen / model) and normalised for a
fingerprint: wall-clock keys dropped, floats rounded, code-version strings set apart."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import re
from pathlib import Path

# keys holding wall-clock measurements (simulated times such as time_s, duration_s, episode_sim_s
# and parking_time_s are behaviour and stay)
TIMING_KEY = re.compile(r"(_ms$|_ms_|^wall_s$|_wall_s$|wall_time|solve_time|_solve_s$|^plan_s$|elapsed|"
                        r"eval_seconds|samples_per_s|epoch_time_s|^seconds$|^timings?$)")
# keys holding code-version strings (legitimately differ between layouts)
VERSION_KEY = re.compile(r"^(code_version|foxglove_sdk|library|.*_version_string)$")


# ----------------------------------------------------------------------------------------------
# generic helpers

def sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def canon(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def norm(obj, nd: int = 9, work: str | None = None, drop=TIMING_KEY):
    """Recursively: drop wall-clock keys, round floats to ``nd`` decimals, replace the work
    directory in strings by ``<work>``, tuples to lists, non-finite floats to strings."""
    if isinstance(obj, dict):
        return {str(k): norm(v, nd, work, drop) for k, v in obj.items() if not (drop and drop.search(str(k)))}
    if isinstance(obj, (list, tuple)):
        return [norm(v, nd, work, drop) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        if not math.isfinite(obj):
            return repr(obj)
        r = round(obj, nd)
        return 0.0 if r == 0 else r  # no -0.0
    if isinstance(obj, str):
        return obj.replace(work, "<work>") if work else obj
    if hasattr(obj, "item"):  # numpy / torch scalars
        return norm(obj.item(), nd, work, drop)
    return repr(obj)


def pick(obj, rx):
    """Every (dotted path, value) of ``obj`` whose key matches ``rx``."""
    out = {}

    def walk(o, p):
        if isinstance(o, dict):
            for k, v in o.items():
                q = f"{p}.{k}" if p else str(k)
                if rx.search(str(k)):
                    out[q] = v if isinstance(v, (int, float, str, bool)) or v is None else repr(v)[:200]
                else:
                    walk(v, q)
        elif isinstance(o, list):
            for i, v in enumerate(o):
                walk(v, f"{p}[{i}]")

    walk(obj, "")
    return out


def strip_keys(obj, rx):
    if isinstance(obj, dict):
        return {k: strip_keys(v, rx) for k, v in obj.items() if not rx.search(str(k))}
    if isinstance(obj, list):
        return [strip_keys(v, rx) for v in obj]
    return obj



# ----------------------------------------------------------------------------------------------
# readers

def read_mcap(path: Path) -> tuple[dict, dict]:
    """(behaviour part, info part) of one MCAP file."""
    from mcap.reader import make_reader

    chans: dict[int, dict] = {}
    order = hashlib.sha256()
    with open(path, "rb") as fh:
        r = make_reader(fh)
        header = r.get_header()
        hashers: dict[int, list] = {}
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.id not in hashers:
                hashers[ch.id] = [hashlib.sha256(), hashlib.sha256(), 0, 0, ch, schema]
            h = hashers[ch.id]
            h[0].update(msg.data)
            h[1].update(f"{msg.log_time},{msg.publish_time},{msg.sequence};".encode())
            h[2] += 1
            h[3] += len(msg.data)
            order.update(ch.topic.encode() + b"\n")
        summary = r.get_summary()
        for h in hashers.values():
            ch, schema = h[4], h[5]
            chans[ch.topic] = {"records": h[2], "bytes": h[3], "data_sha256": h[0].hexdigest(),
                               "times_sha256": h[1].hexdigest(), "message_encoding": ch.message_encoding,
                               "schema": schema.name if schema else None,
                               "schema_encoding": schema.encoding if schema else None,
                               "schema_sha256": sha(schema.data) if schema else None,
                               "channel_metadata": dict(ch.metadata)}
        # channels without messages
        if summary is not None:
            for ch in summary.channels.values():
                if ch.topic not in chans:
                    sc = summary.schemas.get(ch.schema_id)
                    chans[ch.topic] = {"records": 0, "bytes": 0, "data_sha256": sha(b""), "times_sha256": sha(b""),
                                       "message_encoding": ch.message_encoding, "schema": sc.name if sc else None,
                                       "schema_encoding": sc.encoding if sc else None,
                                       "schema_sha256": sha(sc.data) if sc else None,
                                       "channel_metadata": dict(ch.metadata)}
        metas, meta_info = {}, {}
        for m in r.iter_metadata():
            vals, raw = {}, {}
            for k, v in m.metadata.items():
                if VERSION_KEY.search(k):
                    raw[k] = v
                    continue
                try:
                    pv = json.loads(v)
                    if isinstance(pv, (dict, list)):
                        vals[k] = norm(strip_keys(pv, VERSION_KEY), 12)
                        vv = pick(pv, VERSION_KEY)
                        if vv:
                            raw[k] = vv
                        continue
                except (ValueError, TypeError):
                    pass
                vals[k] = v
            metas[m.name] = vals
            meta_info[m.name] = {"raw_sha256": sha(canon(dict(m.metadata))), **raw}
        atts, att_info = {}, {}
        for a in r.iter_attachments():
            entry = {"media_type": a.media_type, "bytes": len(a.data), "log_time": a.log_time,
                     "create_time": a.create_time}
            try:
                pv = json.loads(a.data)
                entry["json_sha256_without_versions"] = sha(canon(norm(strip_keys(pv, VERSION_KEY), 12)))
                vv = pick(pv, VERSION_KEY)
            except (ValueError, UnicodeDecodeError):
                vv = {}
            atts[a.name] = entry
            att_info[a.name] = {"raw_sha256": sha(a.data), **({"versions": vv} if vv else {})}
        stats = summary.statistics if summary is not None else None
    beh = {"profile": header.profile, "channels": dict(sorted(chans.items())), "metadata": metas,
           "attachments": atts, "message_count": sum(c["records"] for c in chans.values())}
    info = {"file_sha256": sha(path.read_bytes()), "file_bytes": path.stat().st_size, "library": header.library,
            "metadata": meta_info, "attachments": att_info, "interleaving_sha256": order.hexdigest(),
            "channel_ids": {c.topic: cid for cid, c in (summary.channels.items() if summary else [])},
            "chunk_count": stats.chunk_count if stats else None}
    return beh, info


def npz_hashes(path: Path) -> dict:
    import numpy as np

    with np.load(path, allow_pickle=False) as d:
        return {k: f"{d[k].dtype.str}{list(d[k].shape)}:{sha(np.ascontiguousarray(d[k]).tobytes())}"
                for k in sorted(d.files)}


def read_csv(path: Path, nd: int, work: str) -> list[dict]:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    out = []
    for r in rows:
        o = {}
        for k, v in r.items():
            if TIMING_KEY.search(k):
                continue
            try:
                f = float(v)
                o[k] = norm(f, nd) if (("." in v) or ("e" in v.lower())) else int(v)
            except (ValueError, TypeError):
                o[k] = v.replace(work, "<work>") if isinstance(v, str) else v
        out.append(o)
    return out


def tensor_sha(t) -> str:
    import torch

    t = t.detach().cpu().contiguous()
    b = t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
    return f"{str(t.dtype).replace('torch.', '')}{list(t.shape)}:{sha(b)}"


def read_checkpoint(path: Path, work: str) -> dict:
    import torch

    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - older formats may need the full unpickler
        ck = torch.load(path, map_location="cpu", weights_only=False)

    def is_sd(d):
        return isinstance(d, dict) and d and all(isinstance(v, torch.Tensor) for v in d.values())

    sd_key = next((k for k in ("model", "state_dict", "model_state_dict") if k in ck and is_sd(ck[k])), None)
    if sd_key is None:
        sd_key = next((k for k, v in ck.items() if is_sd(v)), None)
    out: dict = {}
    if sd_key is not None:
        sd = ck[sd_key]
        h = hashlib.sha256()
        per = {}
        for k in sorted(sd):
            ts = tensor_sha(sd[k])
            per[k] = ts
            h.update(k.encode() + b"\0" + ts.encode() + b"\n")
        out["state_dict_sha256"] = h.hexdigest()
        out["state_dict_tensors"] = len(sd)
        out["state_dict_params"] = int(sum(v.numel() for v in sd.values()))
        out["tensors"] = per
    # every other tensor (optimizer moments, calibration, ...) by its path; scalars normalised
    others, scal = {}, {}

    def walk(o, p):
        if isinstance(o, torch.Tensor):
            others[p] = tensor_sha(o)
        elif isinstance(o, dict):
            for k, v in o.items():
                walk(v, f"{p}.{k}" if p else str(k))
        elif isinstance(o, (list, tuple)) and any(isinstance(x, (torch.Tensor, dict, list, tuple)) for x in o):
            for i, v in enumerate(o):
                walk(v, f"{p}[{i}]")
        else:
            scal[p] = o

    walk({k: v for k, v in ck.items() if k != sd_key}, "")
    out["other_tensors"] = dict(sorted(others.items()))
    out["other_values"] = norm(dict(sorted(scal.items())), 9, work)
    return out
