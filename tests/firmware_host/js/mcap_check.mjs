// Reads MCAP files with Foxglove's own TypeScript implementation (@mcap/core),
// the reader Foxglove uses: the indexed reader for a whole file (summary,
// chunk and message indexes, topic filtering) and the stream reader for a
// file cut off mid-write. Prints one JSON object per file on stdout.
//   node mcap_check.mjs indexed|stream FILE... (NODE_PATH names node_modules)
import { createRequire } from "node:module";
import { open, readFile } from "node:fs/promises";
import path from "node:path";

const require = createRequire(path.join(process.env.NODE_PATH ?? ".", "x.js"));
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const { FileHandleReadable } = require("@mcap/nodejs");

const [mode, ...files] = process.argv.slice(2);
const decompressHandlers = await loadDecompressHandlers();

function tally(out, topic, schemaEncoding, messageEncoding, data, logTime) {
  const t = (out.topics[topic] ??= { count: 0, first_log_ns: null, last_log_ns: null });
  t.count += 1;
  const ns = logTime.toString();
  if (t.first_log_ns === null) t.first_log_ns = ns;
  t.last_log_ns = ns;
  if (schemaEncoding !== "jsonschema" || messageEncoding !== "json") out.not_json += 1;
  JSON.parse(new TextDecoder().decode(data)); // every payload is valid JSON
}

for (const file of files) {
  const out = { file, topics: {}, not_json: 0, metadata: {}, error: null };
  try {
    if (mode === "indexed") {
      const handle = await open(file, "r");
      const reader = await McapIndexedReader.Initialize({
        readable: new FileHandleReadable(handle), decompressHandlers });
      for (const [id, ch] of reader.channelsById) {
        // read topic by topic: this exercises the message indexes Foxglove relies on
        const schema = reader.schemasById.get(ch.schemaId);
        for await (const m of reader.readMessages({ topics: [ch.topic] })) {
          tally(out, ch.topic, schema?.encoding, ch.messageEncoding, m.data, m.logTime);
        }
      }
      for await (const md of reader.readMetadata()) out.metadata[md.name] = Object.fromEntries(md.metadata);
      out.statistics_message_count = reader.statistics ? Number(reader.statistics.messageCount) : null;
      await handle.close();
    } else {
      const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
      stream.append(await readFile(file));
      const channels = new Map(), schemas = new Map();
      for (let rec; (rec = stream.nextRecord()); ) {
        if (rec.type === "Schema") schemas.set(rec.id, rec);
        else if (rec.type === "Channel") channels.set(rec.id, rec);
        else if (rec.type === "Message") {
          const ch = channels.get(rec.channelId);
          tally(out, ch.topic, schemas.get(ch.schemaId)?.encoding, ch.messageEncoding, rec.data, rec.logTime);
        } else if (rec.type === "Metadata") out.metadata[rec.name] = Object.fromEntries(rec.metadata);
      }
      out.done = stream.done();
      out.bytes_left = stream.bytesRemaining();
    }
  } catch (e) {
    out.error = String(e?.message ?? e);
  }
  console.log(JSON.stringify(out));
}
