// The API reference of roial serve, drawn from its OpenAPI schema (/openapi.json) with no library.
"use strict";

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  for (const child of children) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

function resolve(schema, spec) {
  if (schema && schema.$ref) return resolve(spec.components.schemas[schema.$ref.split("/").pop()], spec);
  return schema || {};
}

function typeOf(schema, spec) {
  const s = resolve(schema, spec);
  if (s.anyOf) return s.anyOf.map((x) => typeOf(x, spec)).join(" | ");
  if (s.enum) return s.enum.map((v) => JSON.stringify(v)).join(" | ");
  if (s.const !== undefined) return JSON.stringify(s.const);
  if (s.type === "array") return typeOf(s.items, spec) + "[]";
  if (schema && schema.$ref) return schema.$ref.split("/").pop();
  return s.type || "object";
}

function fieldsTable(schema, spec) {
  const s = resolve(schema, spec);
  if (s.type === "array") return fieldsTable(s.items, spec);
  if (!s.properties) return el("p", {class: "muted"}, typeOf(schema, spec));
  const required = new Set(s.required || []);
  const table = el("table", {class: "fields"},
    el("tr", {}, el("th", {}, "field"), el("th", {}, "type"), el("th", {}, "")));
  for (const [name, prop] of Object.entries(s.properties)) {
    const p = resolve(prop, spec);
    table.append(el("tr", {}, el("td", {}, el("code", {}, name), required.has(name) ? " *" : ""),
      el("td", {}, el("code", {}, typeOf(prop, spec))), el("td", {}, p.description || prop.description || "")));
  }
  return table;
}

async function main() {
  const reference = document.getElementById("reference");
  let spec;
  try {
    const reply = await fetch("/openapi.json");
    spec = await reply.json();
  } catch (err) {
    reference.textContent = "The schema could not be read from /openapi.json: " + err;
    return;
  }
  document.getElementById("title").textContent = spec.info.title + " (" + spec.info.version + ")";
  document.title = spec.info.title;
  reference.replaceChildren(el("p", {}, spec.info.description || ""),
    el("p", {}, "Schema: ", el("a", {href: "/openapi.json"}, "/openapi.json"),
      ". Routes under /api need the header Authorization: Bearer TOKEN when the server was started with a token."));
  for (const [path, operations] of Object.entries(spec.paths)) {
    for (const [method, op] of Object.entries(operations)) {
      const section = el("section", {class: "route"},
        el("h2", {}, el("span", {class: "method " + method}, method.toUpperCase()), " ", el("code", {}, path)),
        el("p", {}, el("strong", {}, op.summary || "")));
      if (op.description) section.append(el("p", {class: "pre"}, op.description));
      if (op.parameters && op.parameters.length) {
        const table = el("table", {class: "fields"},
          el("tr", {}, el("th", {}, "query"), el("th", {}, "type"), el("th", {}, "")));
        for (const p of op.parameters) {
          table.append(el("tr", {}, el("td", {}, el("code", {}, p.name)), el("td", {}, el("code", {}, typeOf(p.schema, spec))),
            el("td", {}, p.description || (p.schema && p.schema.description) || "")));
        }
        section.append(table);
      }
      const body = op.requestBody && op.requestBody.content["application/json"];
      if (body) section.append(el("h3", {}, "Body (application/json)"), fieldsTable(body.schema, spec));
      for (const [code, response] of Object.entries(op.responses || {})) {
        const content = response.content && (response.content["application/json"] || response.content["text/csv"]);
        section.append(el("h3", {}, code + " " + (response.description || "")));
        if (content && content.schema && Object.keys(content.schema).length) section.append(fieldsTable(content.schema, spec));
      }
      reference.append(section);
    }
  }
}

main();
