// Reads a priboot scene log with Foxglove's own libraries and checks every message.
//   node check.mjs LOG.mcap   -> prints a JSON summary; exits 1 on the first problem
// @mcap/core reads the file (indexed reader, so the summary and chunk indexes are checked too);
// @mcap/support decompresses its zstd chunks; each foxglove.* message is JSON-parsed and
// validated against the definition of its schema in @foxglove/schemas (with Ajv).
import { readFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import foxgloveSchemas from "@foxglove/schemas/jsonschema.js";
const foxglove = foxgloveSchemas;
import AjvModule from "ajv";
const Ajv = AjvModule.default ?? AjvModule;

const path = process.argv[2];
const bytes = new Uint8Array(await readFile(path));
const readable = {
  size: async () => BigInt(bytes.byteLength),
  read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
const ajv = new Ajv({ strict: false, allErrors: false });
const validators = new Map();
const summary = { topics: {}, schemas: {}, messages: 0, entities: {}, primitives: {}, images: 0 };
const decoder = new TextDecoder();
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const schema = reader.schemasById.get(channel.schemaId);
  summary.messages += 1;
  summary.topics[channel.topic] = (summary.topics[channel.topic] ?? 0) + 1;
  summary.schemas[channel.topic] = schema.name;
  if (!schema.name.startsWith("foxglove.")) continue;
  if (schema.encoding !== "jsonschema" || channel.messageEncoding !== "json") {
    throw new Error(`${channel.topic}: ${schema.encoding}/${channel.messageEncoding}, not jsonschema/json`);
  }
  const type = schema.name.slice("foxglove.".length);
  if (!(type in foxglove)) throw new Error(`${channel.topic}: ${schema.name} is not a Foxglove schema`);
  if (!validators.has(type)) validators.set(type, ajv.compile(foxglove[type]));
  const value = JSON.parse(decoder.decode(message.data));
  const validate = validators.get(type);
  if (!validate(value)) {
    throw new Error(`${channel.topic} at ${message.logTime}: ${ajv.errorsText(validate.errors)}`);
  }
  if (type === "SceneUpdate") {
    for (const entity of value.entities) {
      summary.entities[entity.id] = (summary.entities[entity.id] ?? 0) + 1;
      for (const kind of ["cubes", "lines", "texts"]) {
        summary.primitives[kind] = (summary.primitives[kind] ?? 0) + entity[kind].length;
      }
    }
  }
  if (type === "CompressedImage") {
    const png = Buffer.from(value.data, "base64");
    if (value.format !== "png" || png.readUInt32BE(0) !== 0x89504e47) throw new Error(`${channel.topic}: not a PNG`);
    summary.images += 1;
  }
}
console.log(JSON.stringify(summary));
