#!/usr/bin/env node
// Reads an MCAP file with an independent implementation (the TypeScript @mcap/core), decodes every message of
// every channel by its channel's message encoding, and prints one JSON line:
//
//   {"ok": true, "library": "@mcap/core 2.2.2", "channels": {topic: {"schema", "encoding", "messages"}},
//    "metadata": [names], "attachments": [names]}                                            exit 0
//   {"ok": false, "error": "..."}                                                            exit 1
//
// usage: node tools/mcap-verify/verify.mjs FILE.mcap [--dump TOPIC]...
//   --dump TOPIC adds "dump": {TOPIC: [decoded messages]} (protobuf as plain objects: 64-bit integers as
//   strings, enums as names, bytes as base64), for tests that check decoded values.
//
// Checks, each a failure when it does not hold:
// * the file opens with McapIndexedReader (header, footer, summary, chunk indexes; CRCs validated);
// * every message read through the index belongs to a known channel and decodes: "json" → JSON.parse,
//   "protobuf" → the channel's schema (encoding "protobuf", a serialized google.protobuf.FileDescriptorSet)
//   loaded with protobufjs, the type named by the schema name; any other message encoding has no decoder;
// * a channel whose schema is "jsonschema" has schema data that parses as JSON;
// * the per-channel counts read equal the Statistics record's channel message counts (when present);
// * a second, sequential pass with McapStreamReader over the whole file sees the same messages per channel;
// * every metadata and attachment record named by the summary reads back (attachment CRCs validated).
import { open, readFile } from "node:fs/promises";

// Imported at run time, so that missing node_modules is reported as one JSON line like any other failure.
let McapIndexedReader, McapStreamReader, CORE_VERSION, loadDecompressHandlers, protobufjs, descriptor;

async function loadLibraries() {
  try {
    ({ McapIndexedReader, McapStreamReader, VERSION: CORE_VERSION } = await import("@mcap/core"));
    ({ loadDecompressHandlers } = await import("@mcap/support"));
    protobufjs = (await import("protobufjs")).default;
    descriptor = (await import("protobufjs/ext/descriptor/index.js")).default;
  } catch (error) {
    throw new Error(`cannot load the verifier's libraries (run \`npm ci\` in tools/mcap-verify): ${error.message}`);
  }
}

class UsageError extends Error {}

// The one line, then the exit code. Not process.exit(): stdout to a pipe is written asynchronously, and exiting
// at once cuts a long line (seen: at 64 KiB).
function report(result) {
  process.stdout.write(JSON.stringify(result) + "\n");
  process.exitCode = result.ok ? 0 : 1;
}

function parseArgs(argv) {
  const files = [];
  const dump = new Set();
  for (let i = 0; i < argv.length; i++) {
    if (argv[i] === "--dump") {
      if (i + 1 >= argv.length) throw new UsageError("--dump needs a topic");
      dump.add(argv[++i]);
    } else if (argv[i].startsWith("--")) {
      throw new UsageError(`unknown option ${argv[i]}; usage: verify.mjs FILE.mcap [--dump TOPIC]...`);
    } else {
      files.push(argv[i]);
    }
  }
  if (files.length !== 1) throw new UsageError("usage: verify.mjs FILE.mcap [--dump TOPIC]...");
  return { file: files[0], dump };
}

class FileReadable {
  constructor(handle, size) {
    this.handle = handle;
    this.fileSize = size;
  }
  async size() {
    return this.fileSize;
  }
  async read(offset, length) {
    if (offset + length > this.fileSize) {
      throw new Error(`read past the end of the file: ${offset}+${length} > ${this.fileSize}`);
    }
    const buffer = new Uint8Array(Number(length));
    let done = 0;
    while (done < buffer.length) {
      const { bytesRead } = await this.handle.read(buffer, done, buffer.length - done, Number(offset) + done);
      if (bytesRead === 0) throw new Error(`short read at ${Number(offset) + done}`);
      done += bytesRead;
    }
    return buffer;
  }
}

const utf8 = new TextDecoder("utf-8", { fatal: true });

// One decoder per channel, built from its schema once.
function makeDecoder(channel, schema) {
  const where = `channel ${channel.id} (${channel.topic})`;
  if (schema && schema.encoding === "jsonschema") {
    try {
      JSON.parse(utf8.decode(schema.data));
    } catch (error) {
      throw new Error(`${where}: jsonschema schema ${schema.name} is not JSON: ${error.message}`);
    }
  }
  switch (channel.messageEncoding) {
    case "json":
      return (data) => JSON.parse(utf8.decode(data));
    case "protobuf": {
      if (!schema) throw new Error(`${where}: protobuf channel without a schema`);
      if (schema.encoding !== "protobuf") {
        throw new Error(`${where}: protobuf channel with schema encoding ${JSON.stringify(schema.encoding)}`);
      }
      let type;
      try {
        const root = protobufjs.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
        type = root.lookupType(schema.name);
      } catch (error) {
        throw new Error(`${where}: cannot load protobuf schema ${schema.name}: ${error.message}`);
      }
      return (data) => type.decode(data);
    }
    default:
      throw new Error(`${where}: no decoder for message encoding ${JSON.stringify(channel.messageEncoding)}`);
  }
}

function toPlain(channel, value) {
  if (channel.messageEncoding !== "protobuf") return value;
  return value.$type.toObject(value, { longs: String, enums: String, bytes: String, defaults: true });
}

async function streamCounts(path, decompressHandlers) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(new Uint8Array(await readFile(path)));
  const counts = new Map();
  for (let record; (record = reader.nextRecord()); ) {
    if (record.type === "Message") counts.set(record.channelId, (counts.get(record.channelId) ?? 0) + 1);
  }
  if (!reader.done()) throw new Error("stream reader: file ends before its footer and closing magic");
  return counts;
}

async function verify(path, dump) {
  const decompressHandlers = await loadDecompressHandlers();
  let handle;
  try {
    handle = await open(path, "r");
  } catch (error) {
    throw new Error(`cannot open ${path}: ${error.message}`);
  }
  try {
    const { size } = await handle.stat();
    const reader = await McapIndexedReader.Initialize({
      readable: new FileReadable(handle, BigInt(size)),
      decompressHandlers,
    });

    const decoders = new Map();
    const counts = new Map();
    for (const [id, channel] of reader.channelsById) {
      const schema = channel.schemaId === 0 ? undefined : reader.schemasById.get(channel.schemaId);
      if (channel.schemaId !== 0 && !schema) {
        throw new Error(`channel ${id} (${channel.topic}): schema ${channel.schemaId} not in the summary`);
      }
      decoders.set(id, makeDecoder(channel, schema));
      counts.set(id, 0);
    }

    const dumped = {};
    for (const topic of dump) dumped[topic] = [];
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      const channel = reader.channelsById.get(message.channelId);
      if (!channel) throw new Error(`message at log time ${message.logTime} on unknown channel ${message.channelId}`);
      let decoded;
      try {
        decoded = decoders.get(message.channelId)(message.data);
      } catch (error) {
        throw new Error(
          `${channel.topic}: message ${counts.get(message.channelId)} (log time ${message.logTime}, ` +
            `sequence ${message.sequence}) does not decode as ${channel.messageEncoding}: ${error.message}`,
        );
      }
      counts.set(message.channelId, counts.get(message.channelId) + 1);
      if (dump.has(channel.topic)) dumped[channel.topic].push(toPlain(channel, decoded));
    }

    if (reader.statistics) {
      for (const [id, channel] of reader.channelsById) {
        const stated = Number(reader.statistics.channelMessageCounts.get(id) ?? 0n);
        if (stated !== counts.get(id)) {
          throw new Error(`${channel.topic}: statistics say ${stated} messages, the index gave ${counts.get(id)}`);
        }
      }
    }

    const streamed = await streamCounts(path, decompressHandlers);
    for (const [id, channel] of reader.channelsById) {
      if ((streamed.get(id) ?? 0) !== counts.get(id)) {
        throw new Error(
          `${channel.topic}: the stream reader saw ${streamed.get(id) ?? 0} messages, the index gave ${counts.get(id)}`,
        );
      }
    }
    for (const id of streamed.keys()) {
      if (!reader.channelsById.has(id)) throw new Error(`stream reader: messages on channel ${id}, not in the summary`);
    }

    const metadata = [];
    for await (const record of reader.readMetadata()) metadata.push(record.name);
    if (metadata.length !== reader.metadataIndexes.length) {
      throw new Error(`read ${metadata.length} metadata records, the summary indexes ${reader.metadataIndexes.length}`);
    }
    const attachments = [];
    for await (const record of reader.readAttachments({ validateCrcs: true })) attachments.push(record.name);
    if (attachments.length !== reader.attachmentIndexes.length) {
      throw new Error(
        `read ${attachments.length} attachments, the summary indexes ${reader.attachmentIndexes.length}`,
      );
    }

    const channels = {};
    for (const [id, channel] of reader.channelsById) {
      const schema = reader.schemasById.get(channel.schemaId);
      const entry = channels[channel.topic] ?? { schema: schema?.name ?? "", encoding: channel.messageEncoding, messages: 0 };
      entry.messages += counts.get(id);
      channels[channel.topic] = entry;
    }
    for (const topic of dump) {
      if (!(topic in channels)) throw new Error(`--dump ${topic}: no such topic in the file`);
    }
    const out = { ok: true, library: `@mcap/core ${CORE_VERSION}`, channels, metadata, attachments };
    if (dump.size) out.dump = dumped;
    return out;
  } finally {
    await handle.close();
  }
}

let file;
try {
  const args = parseArgs(process.argv.slice(2));
  await loadLibraries();
  file = args.file;
  report(await verify(file, args.dump));
} catch (error) {
  const message = error?.message ?? String(error);
  report({ ok: false, error: file === undefined || error instanceof UsageError ? message : `${file}: ${message}` });
}
