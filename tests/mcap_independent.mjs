// Read an MCAP file with the TypeScript MCAP implementation Foxglove uses (@mcap/core,
// decompression from @mcap/support) and print what it found as JSON, for tests/test_log.py.
//
// usage: node mcap_independent.mjs <node prefix with node_modules> <file.mcap>
//
// Two passes: McapStreamReader walks every record from the first byte with CRC checks,
// McapIndexedReader starts from the footer and reads through the summary and indexes.
// Message payloads are decoded with JSON.parse, as Foxglove does for "json" channels.
import { createRequire } from "node:module";
import { open, readFile } from "node:fs/promises";
import { join } from "node:path";

const [prefix, file] = process.argv.slice(2);
const require = createRequire(join(prefix, "package.json"));
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");

const decompressHandlers = await loadDecompressHandlers();
const text = new TextDecoder("utf-8", { fatal: true });
const big = (value) => value.toString();

const streamCounts = {};
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(await readFile(file));
for (let record; (record = stream.nextRecord()) !== undefined; ) {
  streamCounts[record.type] = (streamCounts[record.type] ?? 0) + 1;
}
if (!stream.done()) {
  throw new Error(`stream reader stopped early, ${stream.bytesRemaining()} bytes left`);
}

const handle = await open(file, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, size) => {
    const buffer = new Uint8Array(Number(size));
    await handle.read(buffer, 0, Number(size), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });

const channels = [...reader.channelsById.values()].map((channel) => {
  const schema = reader.schemasById.get(channel.schemaId);
  return {
    id: channel.id,
    topic: channel.topic,
    messageEncoding: channel.messageEncoding,
    schemaName: schema.name,
    schemaEncoding: schema.encoding,
    schema: JSON.parse(text.decode(schema.data)),
  };
});

const messages = [];
for await (const message of reader.readMessages({ validateCrcs: true })) {
  messages.push({
    channelId: message.channelId,
    sequence: message.sequence,
    logTime: big(message.logTime),
    publishTime: big(message.publishTime),
    value: JSON.parse(text.decode(message.data)),
  });
}

const metadata = [];
for await (const record of reader.readMetadata()) {
  metadata.push({ name: record.name, metadata: Object.fromEntries(record.metadata) });
}

const attachments = [];
for await (const record of reader.readAttachments({ validateCrcs: true })) {
  attachments.push({
    name: record.name,
    mediaType: record.mediaType,
    logTime: big(record.logTime),
    createTime: big(record.createTime),
    data: text.decode(record.data),
  });
}

const stats = reader.statistics;
await handle.close();
// JSON.stringify would print -0 as 0; hand it over as the string "-0".
const keepNegativeZero = (key, value) => (Object.is(value, -0) ? "-0" : value);
process.stdout.write(
  JSON.stringify({
    header: reader.header,
    streamCounts,
    channels,
    statistics: {
      messageCount: big(stats.messageCount),
      messageStartTime: big(stats.messageStartTime),
      messageEndTime: big(stats.messageEndTime),
      channelMessageCounts: Object.fromEntries(
        [...stats.channelMessageCounts].map(([id, count]) => [id, big(count)]),
      ),
    },
    chunkCount: reader.chunkIndexes.length,
    messages,
    metadata,
    attachments,
  }, keepNegativeZero),
);
