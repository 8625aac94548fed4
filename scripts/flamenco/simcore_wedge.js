// SPDX-License-Identifier: GPL-3.0-or-later
// simcore Wedge: a Flamenco job type (https://flamenco.blender.org/usage/job-types/).
//
// A scene file and its --vary options become one task per variant, each running
// `simcore wedge ... --variant N` (the N-th variant's `simcore bake`, resumed from its
// checkpoint when a task is retried, skipped when its cache is complete), and a render task
// that depends on all of them: `simcore wedge ... --sheet FRAME`, which finds every variant
// baked and renders the contact sheet DIR/sheet_FFFF.png. The variants' names, files and
// order are simcore's own (docs/wedge.md); this file only counts them.
//
// Install: copy this file into the `scripts` folder next to the Flamenco Manager's
// executable and restart the Manager (docs/wedge.md, "From Flamenco").

const JOB_TYPE = {
    label: "simcore Wedge",
    description: "Bake variants of a simcore scene (one task each) and render their contact sheet",
    settings: [
        { key: "scene", type: "string", subtype: "file_path", required: true,
          description: "The base scene file (TOML), on storage every worker sees" },
        { key: "vary", type: "string", required: true,
          description: "KEY=V1,V2,... one per line or separated by ';' (e.g. materials.sand.friction_angle=30,40)" },
        { key: "out", type: "string", subtype: "dir_path", required: true,
          description: "The wedge's folder (a scene file and a cache a variant), on shared storage" },
        { key: "frames", type: "string", default: "", description: "N or A-B; empty: the scene's frames" },
        { key: "scale", type: "float", default: 1.0, description: "simcore --scale of every bake" },
        { key: "arch", type: "string", default: "", choices: ["", "auto", "cpu", "cuda", "vulkan", "metal"],
          description: "Compute backend of the bakes; empty: the scene's" },
        { key: "sheet", type: "string", default: "",
          description: "Frames of the contact sheet, e.g. 24 or 12,24; empty: no render task" },
        { key: "simcore", type: "string", default: "simcore",
          description: "The simcore executable on the workers" },
    ],
};

// "a,b,[1, 2]" -> ["a", "b", "[1, 2]"]: commas inside brackets or quotes stay (simcore's split_values).
function splitValues(text) {
    const parts = [];
    let depth = 0, quote = "", current = "";
    for (const ch of text) {
        if (quote) {
            if (ch === quote) quote = "";
        } else if (ch === '"' || ch === "'") {
            quote = ch;
        } else if (ch === "[") {
            depth++;
        } else if (ch === "]") {
            depth--;
        } else if (ch === "," && depth === 0) {
            parts.push(current.trim());
            current = "";
            continue;
        }
        current += ch;
    }
    parts.push(current.trim());
    return parts;
}

// The --vary options: [{key, values}], in order.
function parseVary(text) {
    const varies = [];
    for (const line of text.split(/[;\n]/)) {
        const option = line.trim();
        if (!option) continue;
        const at = option.indexOf("=");
        if (at <= 0) throw `vary: expected KEY=V1,V2,...; got "${option}"`;
        const values = splitValues(option.slice(at + 1));
        if (values.some((v) => v === "")) throw `vary: ${option.slice(0, at)}: an empty value in "${option}"`;
        varies.push({ key: option.slice(0, at).trim(), values: values });
    }
    if (!varies.length) throw "vary: give at least one KEY=V1,V2,...";
    return varies;
}

// The variants in simcore's order (the last key varies fastest): [[value index a key]].
function product(varies) {
    let combos = [[]];
    for (const vary of varies) {
        const next = [];
        for (const combo of combos) vary.values.forEach((_, i) => next.push(combo.concat([i])));
        combos = next;
    }
    return combos;
}

// The `simcore wedge` arguments every task shares.
function wedgeArgs(settings, varies) {
    const args = ["wedge", settings.scene, "--out", settings.out, "--progress", "json"];
    for (const vary of varies) args.push("--vary", `${vary.key}=${vary.values.join(",")}`);
    if (settings.frames) args.push("--frames", String(settings.frames));
    if (settings.scale !== undefined && settings.scale !== null) args.push("--scale", String(settings.scale));
    if (settings.arch) args.push("--arch", settings.arch);
    return args;
}

function compileJob(job) {
    const settings = job.settings;
    const varies = parseVary(settings.vary);
    const shared = wedgeArgs(settings, varies);
    const exe = settings.simcore || "simcore";
    const bakes = product(varies).map((combo, i) => {
        const label = combo.map((v, k) => `${varies[k].key.split(".").pop()}=${varies[k].values[v]}`).join(", ");
        const task = author.Task(`bake ${i + 1}: ${label}`, "misc");
        task.addCommand(author.Command("exec", { exe: exe, args: shared.concat(["--variant", String(i + 1)]) }));
        job.addTask(task);
        return task;
    });
    if (!settings.sheet) return;
    const render = author.Task("contact sheet", "blender");
    render.addCommand(author.Command("exec", { exe: exe, args: shared.concat(["--sheet", String(settings.sheet)]) }));
    for (const bake of bakes) render.addDependency(bake);
    job.addTask(render);
}

if (typeof module !== "undefined") module.exports = { JOB_TYPE, compileJob, parseVary, product, splitValues };
