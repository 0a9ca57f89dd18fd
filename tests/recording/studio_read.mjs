// Read a recording the way Foxglove Studio does, and print what was found as JSON.
//
//   node studio_read.mjs FILE.mcap
//
// The file is opened with @mcap/core's McapIndexedReader (what Studio picks whenever the summary
// has chunk indexes), every message is read in log-time order, telemetry is decoded from CDR with
// @foxglove/rosmsg + @foxglove/rosmsg2-serialization, protobuf channels with the schema's own
// FileDescriptorSet (@mcap/support), and JSON channels are parsed and their JSON Schema walked
// under the rule Studio's JSON Schema parser applies (every property has a supported `type`,
// every object its `properties`, every array its typed `items`). Any failure is reported, never
// hidden: the test compares these counts with the recorder's own.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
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

async function main() {
  const file = process.argv[2];
  const handle = await open(file, "r");
  const { size } = await handle.stat();
  const out = {
    messages: 0, by_topic: {}, decoded: {}, schemas: {}, schema_errors: {}, errors: [],
    frames: [], entities: [], telemetry_seq: [], first_log_time: null, last_log_time: null,
  };
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileReadable(handle, size),
      decompressHandlers: await loadDecompressHandlers(),
    });
    const decoders = new Map();
    for (const [id, channel] of reader.channelsById) {
      const schema = reader.schemasById.get(channel.schemaId);
      out.schemas[channel.topic] = schema ? `${schema.encoding}:${schema.name}` : "";
      try {
        if (schema?.encoding === "ros2msg" && channel.messageEncoding === "cdr") {
          const defs = parseMessageDefinition(new TextDecoder().decode(schema.data), { ros2: true });
          const r = new MessageReader(defs);
          decoders.set(id, (data) => r.readMessage(data));
        } else if (schema?.encoding === "protobuf" && channel.messageEncoding === "protobuf") {
          const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
          decoders.set(id, (data) => type.toObject(type.decode(data), { defaults: true }));
        } else if (schema?.encoding === "jsonschema" && channel.messageEncoding === "json") {
          walkSchema(JSON.parse(new TextDecoder().decode(schema.data)), "");
          decoders.set(id, (data) => JSON.parse(new TextDecoder().decode(data)));
        } else {
          throw new Error(`no decoder for ${schema?.encoding}/${channel.messageEncoding}`);
        }
      } catch (err) {
        out.schema_errors[channel.topic] = String(err.message ?? err);
      }
    }
    for await (const msg of reader.readMessages()) {
      const topic = reader.channelsById.get(msg.channelId).topic;
      out.messages += 1;
      out.by_topic[topic] = (out.by_topic[topic] ?? 0) + 1;
      out.first_log_time ??= msg.logTime.toString();
      out.last_log_time = msg.logTime.toString();
      const decode = decoders.get(msg.channelId);
      if (!decode) continue;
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
  } catch (err) {
    out.errors.push(`reader: ${err.message ?? err}`);
  } finally {
    await handle.close();
  }
  process.stdout.write(JSON.stringify(out));
}

main().catch((err) => {
  process.stderr.write(`${err.stack ?? err}\n`);
  process.exit(1);
});
