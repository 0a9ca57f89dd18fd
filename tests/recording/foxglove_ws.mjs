// Connect to `helilab foxglove` the way a Foxglove WebSocket client does, and print what was seen as JSON.
//
//   node --experimental-websocket foxglove_ws.mjs PORT live|replay
//
// @foxglove/ws-protocol's FoxgloveClient over a WebSocket offering its default subprotocol
// (FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.websocket.v1") and nothing else: it subscribes
// to the rig's telemetry (decoded from CDR with @foxglove/rosmsg + @foxglove/rosmsg2-serialization)
// and transforms (protobuf, with the channel's own FileDescriptorSet), gets parameters and counts
// time messages. On a replay it then pauses, seeks and changes speed; FoxgloveClient has no
// playback control, so those requests and the playback states are the spec's binary messages
// (client 0x03, server 0x05), and each reply is printed with the time messages and states that
// follow it.
import wsProtocol from "@foxglove/ws-protocol";
import { protobufFromBinaryDescriptor } from "@mcap/support";
import { parse as parseMessageDefinition } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const { FoxgloveClient } = wsProtocol;
const [port, mode] = process.argv.slice(2);
const PLAYBACK_CONTROL = 0x03;
const PLAYBACK_STATE = 0x05;
const STATUS = ["playing", "paused", "buffering", "ended"];

const ws = new WebSocket(`ws://127.0.0.1:${port}`, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const out = { offered: [FoxgloveClient.SUPPORTED_SUBPROTOCOL], errors: [], telemetry: [], tf: 0, frames: [],
  times: [], states: [], replies: {} };
const decoders = new Map();
let startNs = 0n;

function fail(msg) {
  out.errors.push(String(msg));
}

function decoder(channel) {
  if (channel.encoding === "cdr" && channel.schemaEncoding === "ros2msg") {
    const reader = new MessageReader(parseMessageDefinition(channel.schema, { ros2: true }));
    return (data) => reader.readMessage(data);
  }
  if (channel.encoding === "protobuf") {
    const type = protobufFromBinaryDescriptor(Buffer.from(channel.schema, "base64")).lookupType(channel.schemaName);
    return (data) => type.toObject(type.decode(data), { longs: Number });
  }
  throw new Error(`no decoder for ${channel.topic} (${channel.encoding})`);
}

ws.addEventListener("message", (event) => {          // FoxgloveClient reports opcode 0x05 as unknown
  if (event.data instanceof ArrayBuffer && new Uint8Array(event.data)[0] === PLAYBACK_STATE) {
    const v = new DataView(event.data);
    const n = v.getUint32(15, true);
    const st = { status: STATUS[v.getUint8(1)], t: Number(v.getBigUint64(2, true) - startNs) / 1e9,
      speed: v.getFloat32(10, true), didSeek: v.getUint8(14) === 1,
      requestId: new TextDecoder().decode(new Uint8Array(event.data, 19, n)), at: performance.now() / 1e3 };
    if (st.requestId) out.replies[st.requestId] = st;
    else out.states.push(st);
  }
});

function playback(pause, speed, seekS, id) {
  const rid = new TextEncoder().encode(id);
  const buf = new ArrayBuffer(19 + rid.length);
  const v = new DataView(buf);
  v.setUint8(0, PLAYBACK_CONTROL);
  v.setUint8(1, pause ? 1 : 0);
  v.setFloat32(2, speed, true);
  v.setUint8(6, seekS === null ? 0 : 1);
  v.setBigUint64(7, seekS === null ? 0n : startNs + BigInt(Math.round(seekS * 1e9)), true);
  v.setUint32(15, rid.length, true);
  new Uint8Array(buf, 19).set(rid);
  ws.send(buf);
}

const sleep = (s) => new Promise((r) => setTimeout(r, s * 1000));
async function until(cond, s, what) {
  const end = performance.now() + s * 1000;
  while (!cond()) {
    if (performance.now() > end) throw new Error(`timed out waiting for ${what}`);
    await sleep(0.05);
  }
}

client.on("error", (e) => {
  if (!String(e?.message ?? e).includes("opcode in binary message: 5")) fail(e?.message ?? e);
});
client.on("open", () => { out.protocol = ws.protocol; });
client.on("serverInfo", (info) => {
  out.capabilities = info.capabilities;
  if (info.dataStartTime) {
    startNs = BigInt(info.dataStartTime.sec) * 1000000000n + BigInt(info.dataStartTime.nsec);
    const end = BigInt(info.dataEndTime.sec) * 1000000000n + BigInt(info.dataEndTime.nsec);
    out.duration = Number(end - startNs) / 1e9;
  }
});
client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (!ch.topic.endsWith("/telemetry") && !ch.topic.endsWith("/tf")) continue;
    try {
      decoders.set(client.subscribe(ch.id), [ch.topic.endsWith("/tf") ? "tf" : "telemetry", decoder(ch)]);
    } catch (e) {
      fail(e.message);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const [kind, decode] = decoders.get(subscriptionId) ?? [];
  try {
    const msg = decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    if (kind === "telemetry") {
      out.telemetry.push([Number(msg.seq), Number(timestamp - startNs) / 1e9, performance.now() / 1e3]);
    } else if (kind === "tf") {
      out.tf += 1;
      if (out.frames.length === 0) out.frames = msg.transforms.map((t) => [t.parentFrameId ?? t.parent_frame_id, t.childFrameId ?? t.child_frame_id]);
    }
  } catch (e) {
    fail(`${kind}: ${e.message}`);
  }
});
client.on("time", ({ timestamp }) => out.times.push([Number(timestamp - startNs) / 1e9, performance.now() / 1e3]));
client.on("parameterValues", (msg) => {
  out.parameters = Object.fromEntries(msg.parameters.map((p) => [p.name, p.value]));
  out.parametersId = msg.id;
});

async function replay() {
  // each step: the request, its reply, then a second of what follows
  for (const [id, pause, speed, seek] of [["pause", true, 1.0, null], ["seek", true, 1.0, 1.0],
    ["speed", false, 2.0, null]]) {
    out.replies[`${id}_sent`] = performance.now() / 1e3;
    playback(pause, speed, seek, id);
    await until(() => out.replies[id], 10, `the reply to ${id}`);
    await sleep(1.5);
  }
}

try {
  await until(() => out.capabilities, 20, "the server's info");
  if (mode === "replay") {                            // the replay waits paused at 0 s: play it
    playback(false, 1.0, 0.0, "start");
    await until(() => out.replies.start, 10, "the reply to start");
  }
  await until(() => out.telemetry.length > 200 && out.tf > 3, 60, "telemetry and transforms");
  client.getParameters(["config.mode", "design.lqr.K"], "params");
  await until(() => out.parametersId === "params", 10, "the parameters");
  if (mode === "replay") await replay();
  else await sleep(2.0);
} catch (e) {
  fail(e.message);
}
out.now = performance.now() / 1e3;
client.close();
process.stdout.write(JSON.stringify(out));
process.exit(0);
