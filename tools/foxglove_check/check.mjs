// Open a ctxlog MCAP with Foxglove's reader (@mcap/core) and decode every protobuf channel
// from its embedded FileDescriptorSet with protobufjs, the way Foxglove's player does.
// Prints one JSON object: per topic the message count and the first message's plottable paths.
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import zstd from "@foxglove/wasm-zstd";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import { open } from "node:fs/promises";

await zstd.isLoaded;
const fh = await open(process.argv[2], "r");
const reader = await McapIndexedReader.Initialize({
  readable: new FileHandleReadable(fh),
  decompressHandlers: { zstd: (buf, size) => zstd.decompress(buf, Number(size)) },
});
const types = new Map();
for (const ch of reader.channelsById.values()) {
  const schema = reader.schemasById.get(ch.schemaId);
  if (schema.encoding !== "protobuf") continue;
  const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
  types.set(ch.id, root.lookupType(schema.name));
}
const out = {};
for await (const msg of reader.readMessages()) {
  const ch = reader.channelsById.get(msg.channelId);
  const t = types.get(msg.channelId);
  const rec = (out[ch.topic] ??= { count: 0 });
  rec.count++;
  if (t && rec.count === 1) {
    const obj = t.toObject(t.decode(msg.data), { longs: String, bytes: String, defaults: true });
    if (obj.data) obj.data = `<${obj.data.length} base64 chars>`;
    rec.first = obj;
  }
}
console.log(JSON.stringify(out));
await fh.close();
