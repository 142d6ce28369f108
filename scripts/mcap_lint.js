#!/usr/bin/env node
// An independent check of MCAP episode files with the TypeScript MCAP library Foxglove uses.
//
//   npm install --prefix /tmp/mcaplint @mcap/core fzstd protobufjs
//   NODE_PATH=/tmp/mcaplint/node_modules node scripts/mcap_lint.js out/dataset/episodes/*.mcap
//
// For each file: reads every record with @mcap/core's stream reader (chunk and attachment CRCs
// checked), checks the data-section and summary CRCs, opens the summary with the indexed reader
// and compares its statistics with the records read, and lints what Foxglove's panels need:
// no message with log time or publish time 0, messages in log-time order, and no protobuf payload
// whose `timestamp` (at any depth) is 0 (payloads are decoded with protobufjs from the channel's
// FileDescriptorSet). Prints one JSON object per file ({file, messages, errors, warnings}); the
// exit status is 0 only when no file has an error or (strict mode, the default) a warning.

"use strict";
const fs = require("fs");
const { McapStreamReader, McapIndexedReader } = require("@mcap/core");
const { crc32 } = require("@foxglove/crc");
const fzstd = require("fzstd");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const decompressHandlers = {
  zstd: (buf, size) => fzstd.decompress(buf, new Uint8Array(Number(size))),
  "": (buf) => buf,
};

function zeroTimestamps(obj, path, out) {
  // Collect the paths of `timestamp` fields that are {seconds: 0, nanos: 0} (or absent parts).
  if (obj === null || typeof obj !== "object") return;
  for (const [k, v] of Object.entries(obj)) {
    if (k === "timestamp" && v && typeof v === "object" && !Array.isArray(v)) {
      const s = Number(v.seconds ?? 0);
      const n = Number(v.nanos ?? v.nsec ?? 0);
      if (s === 0 && n === 0) out.push(path + k);
    } else if (Array.isArray(v)) {
      v.forEach((e, i) => zeroTimestamps(e, `${path}${k}[${i}].`, out));
    } else if (v && typeof v === "object") {
      zeroTimestamps(v, `${path}${k}.`, out);
    }
  }
}

class Readable {
  constructor(buf) { this.buf = buf; }
  async size() { return BigInt(this.buf.length); }
  async read(offset, length) { return this.buf.subarray(Number(offset), Number(offset + length)); }
}

async function lint(file) {
  const buf = new Uint8Array(fs.readFileSync(file));
  const errors = [];
  const warnings = [];
  const warnOnce = new Set();
  const warn = (key, text) => { if (!warnOnce.has(key)) { warnOnce.add(key); warnings.push(text); } };
  const schemas = new Map();
  const channels = new Map();
  const types = new Map(); // channel id -> protobuf Type or null
  const counts = new Map();
  let messages = 0;
  let lastLog = -1n;
  let dataEnd = null;
  let footer = null;
  try {
    const reader = new McapStreamReader({ validateCrcs: true, decompressHandlers });
    reader.append(buf);
    for (let rec; (rec = reader.nextRecord()); ) {
      switch (rec.type) {
        case "Schema": schemas.set(rec.id, rec); break;
        case "Channel": channels.set(rec.id, rec); break;
        case "Message": {
          messages += 1;
          const ch = channels.get(rec.channelId);
          const topic = ch ? ch.topic : `channel ${rec.channelId}`;
          counts.set(rec.channelId, (counts.get(rec.channelId) || 0) + 1);
          if (rec.logTime === 0n) warn(`log0 ${topic}`, `${topic}: a message has log time 0`);
          if (rec.publishTime === 0n) warn(`pub0 ${topic}`, `${topic}: a message has publish time 0`);
          if (rec.logTime < lastLog) warn(`order ${topic}`, `${topic}: a message is out of log-time order`);
          lastLog = rec.logTime > lastLog ? rec.logTime : lastLog;
          if (ch && ch.messageEncoding === "protobuf") {
            if (!types.has(ch.id)) {
              const sc = schemas.get(ch.schemaId);
              let type = null;
              try {
                const fds = descriptor.FileDescriptorSet.decode(sc.data);
                type = protobuf.Root.fromDescriptor(fds).lookupType(sc.name);
              } catch (e) {
                errors.push(`${topic}: schema ${sc && sc.name} does not load: ${e.message}`);
              }
              types.set(ch.id, type);
            }
            const type = types.get(ch.id);
            if (type) {
              let obj;
              try {
                obj = type.toObject(type.decode(rec.data), { longs: Number, defaults: true });
              } catch (e) {
                errors.push(`${topic}: a message does not decode: ${e.message}`);
              }
              const zeros = [];
              if (obj) zeroTimestamps(obj, "", zeros);
              if (zeros.length) warn(`ts0 ${topic}`, `${topic}: ${zeros[0]} is 0`);
            }
          }
          break;
        }
        case "Attachment":
          if (rec.logTime === 0n) warn(`att ${rec.name}`, `attachment ${rec.name}: log time 0`);
          break;
        case "DataEnd": dataEnd = rec; break;
        case "Footer": footer = rec; break;
        default: break;
      }
    }
    if (!reader.done()) errors.push("the file ends inside a record");
  } catch (e) {
    errors.push(`stream reader: ${e.message}`);
  }
  if (footer && dataEnd && footer.summaryStart > 0n) {
    const dataEndStart = Number(footer.summaryStart) - (1 + 8 + 4);
    if (dataEnd.dataSectionCrc !== 0 && crc32(buf.subarray(0, dataEndStart)) !== dataEnd.dataSectionCrc) {
      errors.push("data section CRC mismatch");
    }
    if (dataEnd.dataSectionCrc === 0) warn("dcrc", "no data section CRC");
    const crcEnd = buf.length - 8 - 4;
    if (footer.summaryCrc !== 0 && crc32(buf.subarray(Number(footer.summaryStart), crcEnd)) !== footer.summaryCrc) {
      errors.push("summary CRC mismatch");
    }
    if (footer.summaryCrc === 0) warn("scrc", "no summary CRC");
  } else if (!errors.length) {
    errors.push("no summary section");
  }
  try {
    const idx = await McapIndexedReader.Initialize({ readable: new Readable(buf), decompressHandlers });
    const st = idx.statistics;
    if (!st) errors.push("no statistics record");
    else {
      if (Number(st.messageCount) !== messages) errors.push(`statistics: ${st.messageCount} messages, read ${messages}`);
      if (st.messageStartTime === 0n) warn("st0", "statistics: message start time 0");
      for (const [id, n] of counts) {
        if (Number(st.channelMessageCounts.get(id) || 0) !== n) errors.push(`statistics: channel ${id} count differs`);
      }
    }
    let n = 0;
    for await (const _ of idx.readMessages({ validateCrcs: true })) n += 1; // eslint-disable-line no-unused-vars
    if (n !== messages) errors.push(`indexed reader: ${n} messages, stream reader ${messages}`);
  } catch (e) {
    errors.push(`indexed reader: ${e.message}`);
  }
  return { file, messages, errors, warnings };
}

(async () => {
  const files = process.argv.slice(2);
  if (!files.length) {
    console.error("usage: node scripts/mcap_lint.js FILE.mcap...");
    process.exit(2);
  }
  let bad = 0;
  for (const f of files) {
    const r = await lint(f);
    if (r.errors.length || r.warnings.length) bad += 1;
    console.log(JSON.stringify(r));
  }
  process.exit(bad ? 1 : 0);
})();
