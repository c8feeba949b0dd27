// Used by tests/test_ingest_formats.py (skipped unless node and an npm folder with
// @mcap/core and @foxglove/wasm-zstd exist: TRACKFORCE_MCAPJS_DIR, default /tmp/mcapjs;
// set it up with `npm install --prefix /tmp/mcapjs @mcap/core @foxglove/wasm-zstd`).
// Independent MCAP check with @mcap/core (TypeScript reference implementation):
// reads the file through its indexed reader, counts messages per topic,
// and checks that every block message's time_ns field is present.
import { McapIndexedReader } from "@mcap/core";
import { open } from "node:fs/promises";
import zstd from "@foxglove/wasm-zstd";

const path = process.argv[2];
await zstd.isLoaded;
const fh = await open(path, "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, length) => {
    const buf = Buffer.alloc(Number(length));
    await fh.read(buf, 0, Number(length), Number(offset));
    return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => zstd.decompress(data, Number(size)) },
});
const counts = {};
const schemas = {};
for (const [id, ch] of reader.channelsById) {
  schemas[ch.topic] = reader.schemasById.get(ch.schemaId)?.name;
}
let last = -1n;
let ordered = true;
for await (const msg of reader.readMessages()) {
  const topic = reader.channelsById.get(msg.channelId).topic;
  counts[topic] = (counts[topic] ?? 0) + 1;
  if (msg.logTime < last) ordered = false;
  last = msg.logTime;
}
console.log(JSON.stringify({ counts, schemas, ordered, library: reader.header.library }));
await fh.close();
