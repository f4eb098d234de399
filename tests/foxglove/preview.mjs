// A top-down picture of a scene log at one moment, drawn from its /foxglove/* messages as
// Foxglove's readers decode them (the README's picture; Foxglove itself does not run offline).
//   node preview.mjs LOG.mcap OUT.html SECONDS
import { readFile, writeFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";

const [path, out, atText] = process.argv.slice(2);
const bytes = new Uint8Array(await readFile(path));
const readable = {
  size: async () => BigInt(bytes.byteLength),
  read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
const atNs = BigInt(Math.round(Number(atText) * 1e9));
const latest = {};
const decoder = new TextDecoder();
for await (const message of reader.readMessages()) {
  const topic = reader.channelsById.get(message.channelId).topic;
  if (!topic.startsWith("/foxglove/") || message.logTime > atNs) continue;
  latest[topic] = JSON.parse(decoder.decode(message.data));
}
const tf = latest["/foxglove/tf"];
const [cx, cy, half] = [tf.translation.x, tf.translation.y, 45];
const px = (x) => ((x - (cx - half)) * 10).toFixed(1);
const py = (y) => (((cy + half) - y) * 10).toFixed(1);
const rgba = (c) => `rgba(${Math.round(c.r * 255)},${Math.round(c.g * 255)},${Math.round(c.b * 255)},${c.a})`;
const parts = [];
for (const topic of ["/foxglove/map", "/foxglove/route", "/foxglove/signals", "/foxglove/actors"]) {
  for (const entity of latest[topic]?.entities ?? []) {
    for (const line of entity.lines) {
      const pts = line.points;
      const step = line.type === 2 ? 2 : 1;
      for (let i = 0; i + 1 < pts.length; i += step) {
        const colour = rgba(line.colors.length ? line.colors[i] : line.color);
        parts.push(`<line x1="${px(pts[i].x)}" y1="${py(pts[i].y)}" x2="${px(pts[i + 1].x)}" y2="${py(pts[i + 1].y)}" ` +
          `stroke="${colour}" stroke-width="${Math.max(1, line.thickness * 10)}"/>`);
      }
    }
    for (const cube of entity.cubes) {
      const q = cube.pose.orientation;
      const yaw = 2 * Math.atan2(q.z, q.w) * 180 / Math.PI;
      const [x, y] = [px(cube.pose.position.x), py(cube.pose.position.y)];
      parts.push(`<rect x="${-cube.size.x * 5}" y="${-cube.size.y * 5}" width="${cube.size.x * 10}" height="${cube.size.y * 10}" ` +
        `fill="${rgba(cube.color)}" stroke="black" transform="translate(${x} ${y}) rotate(${-yaw})"/>`);
    }
    for (const text of entity.texts) {
      parts.push(`<text x="${px(text.pose.position.x) - 40}" y="${py(text.pose.position.y) - 22}" fill="white" ` +
        `font-size="16" font-family="sans-serif">${text.text}</text>`);
    }
  }
}
const bev = latest["/foxglove/bev"];
const html = `<!DOCTYPE html><html><body style="margin:0;background:#15171c;display:flex;gap:12px;align-items:flex-start">
<svg width="900" height="900" style="background:#202328">${parts.join("")}</svg>
<div style="color:#ddd;font-family:sans-serif;font-size:14px"><img src="data:image/png;base64,${bev.data}"
 style="width:432px;image-rendering:pixelated"><p>/foxglove/bev at ${atText} s</p>
<p>3D scene: /foxglove/map, /route, /signals, /actors<br>(top-down, 90 m around the ego)</p></div></body></html>`;
await writeFile(out, html);
