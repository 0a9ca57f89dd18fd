// Read a recording the way Foxglove Studio does, and print what was found as JSON.
//
//   node studio_read.mjs FILE.mcap
//   node studio_read.mjs --seek N FILE.mcap   (benchmark: N seeks to random times, each to its first message)
//
// The file is opened with @mcap/core's McapIndexedReader when its summary has chunk indexes (what
// Studio picks then), else read with McapStreamReader (a file a crash left unfinalised); every
// message is read, telemetry is decoded from CDR with
// @foxglove/rosmsg + @foxglove/rosmsg2-serialization, protobuf channels with the schema's own
// FileDescriptorSet (@mcap/support), and JSON channels are parsed and their JSON Schema walked
// under the rule Studio's JSON Schema parser applies (every property has a supported `type`,
// every object its `properties`, every array its typed `items`). Any failure is reported, never
// hidden: the test compares these counts with the recorder's own.
import { open } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import { parse as parseMessageDefinition } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const TYPES = new Set(["object", "array", "string", "number", "integer", "boolean"]);

function walkSchema(schema, path) {
  const type = schema?.type;
  if (!TYPES.has(type)) {
    throw new Error(`Unsupported type ${type} for ${path}`);
  }
  if (type === "object") {
    if (typeof schema.properties !== "object" || schema.properties === null) {
      throw new Error(`object ${path} has no properties`);
    }
    for (const [name, sub] of Object.entries(schema.properties)) {
      walkSchema(sub, path ? `${path}.${name}` : name);
    }
  } else if (type === "array") {
    walkSchema(schema.items, `${path}[]`);
  }
}

class FileReadable {
  constructor(handle, size) {
    this.handle = handle;
    this.bytes = size;
  }
  async size() {
    return BigInt(this.bytes);
  }
  async read(offset, size) {
    const buf = new Uint8Array(Number(size));
    await this.handle.read(buf, 0, Number(size), Number(offset));
    return buf;
  }
}

function decoderFor(schema, channel) {
  if (schema?.encoding === "ros2msg" && channel.messageEncoding === "cdr") {
    const defs = parseMessageDefinition(new TextDecoder().decode(schema.data), { ros2: true });
    const r = new MessageReader(defs);
    return (data) => r.readMessage(data);
  }
  if (schema?.encoding === "protobuf" && channel.messageEncoding === "protobuf") {
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { defaults: true });
  }
  if (schema?.encoding === "jsonschema" && channel.messageEncoding === "json") {
    walkSchema(JSON.parse(new TextDecoder().decode(schema.data)), "");
    return (data) => JSON.parse(new TextDecoder().decode(data));
  }
  throw new Error(`no decoder for ${schema?.encoding}/${channel.messageEncoding}`);
}

class Tally {
  constructor() {
    this.out = {
      reader: "", messages: 0, by_topic: {}, decoded: {}, schemas: {}, schema_errors: {}, errors: [],
      frames: [], entities: [], telemetry_seq: [], first_log_time: null, last_log_time: null,
    };
    this.decoders = new Map();
    this.topics = new Map();
  }
  channel(channel, schema) {
    if (this.topics.has(channel.id)) return;
    this.topics.set(channel.id, channel.topic);
    this.out.schemas[channel.topic] = schema ? `${schema.encoding}:${schema.name}` : "";
    try {
      this.decoders.set(channel.id, decoderFor(schema, channel));
    } catch (err) {
      this.out.schema_errors[channel.topic] = String(err.message ?? err);
    }
  }
  message(msg) {
    const out = this.out;
    const topic = this.topics.get(msg.channelId);
    out.messages += 1;
    out.by_topic[topic] = (out.by_topic[topic] ?? 0) + 1;
    out.first_log_time ??= msg.logTime.toString();
    out.last_log_time = msg.logTime.toString();
    const decode = this.decoders.get(msg.channelId);
    if (!decode) return;
    try {
      const value = decode(msg.data);
      out.decoded[topic] = (out.decoded[topic] ?? 0) + 1;
      if (topic.endsWith("/telemetry")) {
        out.telemetry_seq.push(value.seq);
      } else if (topic.endsWith("/tf") && out.frames.length === 0) {
        out.frames = value.transforms.map((t) => [t.parent_frame_id, t.child_frame_id]);
      } else if (topic.endsWith("/scene") && out.entities.length === 0) {
        out.entities = value.entities.map((e) => [e.id, e.frame_id]);
      }
    } catch (err) {
      if (out.errors.length < 10) out.errors.push(`${topic}: ${err.message ?? err}`);
    }
  }
}

// Studio's choice: the indexed reader when the file has a summary with chunk indexes, else a stream.
async function readIndexed(handle, size, tally, decompressHandlers) {
  const reader = await McapIndexedReader.Initialize({ readable: new FileReadable(handle, size), decompressHandlers });
  if (reader.chunkIndexes.length === 0) return false;
  tally.out.reader = "indexed";
  for (const channel of reader.channelsById.values()) {
    tally.channel(channel, reader.schemasById.get(channel.schemaId));
  }
  for await (const msg of reader.readMessages()) tally.message(msg);
  return true;
}

async function readStream(handle, tally, decompressHandlers) {
  tally.out.reader = "stream";
  const reader = new McapStreamReader({ decompressHandlers });
  const schemas = new Map();
  reader.append(new Uint8Array(await handle.readFile()));
  for (let rec; (rec = reader.nextRecord()); ) {
    if (rec.type === "Schema") schemas.set(rec.id, rec);
    else if (rec.type === "Channel") tally.channel(rec, schemas.get(rec.schemaId));
    else if (rec.type === "Message") tally.message(rec);
  }
}

async function seekBench(file, trials) {
  const handle = await open(file, "r");
  const { size } = await handle.stat();
  const t0 = performance.now();
  const reader = await McapIndexedReader.Initialize({
    readable: new FileReadable(handle, size), decompressHandlers: await loadDecompressHandlers(),
  });
  const openMs = performance.now() - t0;
  const start = reader.statistics.messageStartTime;
  const span = Number(reader.statistics.messageEndTime - start);
  const times = [];
  let seed = 1;
  for (let i = 0; i < trials; i++) {
    seed = (seed * 48271) % 2147483647;                      // deterministic pseudo-random targets
    const target = start + BigInt(Math.floor((seed / 2147483647) * span));
    const t = performance.now();
    for await (const msg of reader.readMessages({ startTime: target })) {
      if (msg.logTime < target) throw new Error("seek returned a message before its target");
      break;
    }
    times.push(performance.now() - t);
  }
  await handle.close();
  times.sort((a, b) => a - b);
  process.stdout.write(JSON.stringify({ open_ms: openMs, p50_ms: times[Math.floor(trials / 2)],
                                        max_ms: times[trials - 1] }));
}

async function main() {
  if (process.argv[2] === "--seek") {
    await seekBench(process.argv[4], Number(process.argv[3]));
    return;
  }
  const file = process.argv[2];
  const handle = await open(file, "r");
  const { size } = await handle.stat();
  const tally = new Tally();
  const decompressHandlers = await loadDecompressHandlers();
  try {
    let indexed = false;
    try {
      indexed = await readIndexed(handle, size, tally, decompressHandlers);
    } catch (err) {
      if (tally.out.reader === "indexed") throw err;      // a summary that the indexed reader fails on
    }
    if (!indexed) await readStream(handle, tally, decompressHandlers);
  } catch (err) {
    tally.out.errors.push(`${tally.out.reader} reader: ${err.message ?? err}`);
  } finally {
    await handle.close();
  }
  process.stdout.write(JSON.stringify(tally.out));
}

main().catch((err) => {
  process.stderr.write(`${err.stack ?? err}\n`);
  process.exit(1);
});
