// The simcore Wedge job type's compileJob under Node, with stand-ins for Flamenco's `author`
// and job objects: `node scripts/flamenco/test_simcore_wedge.js` asserts the tasks and prints
// them as JSON (tests/commands/test_wedge.py checks their arguments against simcore's parser).
"use strict";
const assert = require("node:assert/strict");

globalThis.author = {
    Task: (name, type) => ({ name, type, commands: [], dependencies: [],
                             addCommand(command) { this.commands.push(command); },
                             addDependency(task) { this.dependencies.push(task.name); } }),
    Command: (type, parameters) => ({ type, parameters }),
};
const { JOB_TYPE, compileJob, splitValues } = require("./simcore_wedge.js");

function compiled(settings) {
    const job = { settings, tasks: [], addTask(task) { this.tasks.push(task); } };
    compileJob(job);
    return job.tasks;
}

const settings = {
    scene: "/farm/shots/sh010/sand.toml", out: "/farm/shots/sh010/wedge", frames: "1-48", scale: 0.5,
    arch: "cuda", sheet: "24", simcore: "/opt/simcore/bin/simcore",
    vary: "materials.sand.friction_angle=20,30,40\nemitters.0.velocity=[0, 0, -1],[0, 0, -2]",
};
const tasks = compiled(settings);
assert.equal(tasks.length, 3 * 2 + 1);
const bakes = tasks.slice(0, 6), render = tasks[6];
assert.deepEqual(bakes.map((t) => t.name.split(":")[0]), [1, 2, 3, 4, 5, 6].map((i) => `bake ${i}`));
assert.equal(bakes[1].name, "bake 2: friction_angle=20, velocity=[0, 0, -2]");
for (const [i, task] of bakes.entries()) {
    assert.equal(task.commands.length, 1);
    const { type, parameters } = task.commands[0];
    assert.equal(type, "exec");
    assert.equal(parameters.exe, "/opt/simcore/bin/simcore");
    assert.deepEqual(parameters.args.slice(-2), ["--variant", String(i + 1)]);
    assert.deepEqual(task.dependencies, []);
}
assert.equal(render.name, "contact sheet");
assert.deepEqual(render.dependencies, bakes.map((t) => t.name));
assert.deepEqual(render.commands[0].parameters.args.slice(-2), ["--sheet", "24"]);
assert.deepEqual(splitValues('a,"b,c",[1, 2]'), ["a", '"b,c"', "[1, 2]"]);

// No sheet: the bakes alone; a bad vary is refused when the job is compiled.
assert.equal(compiled({ ...settings, sheet: "" }).length, 6);
assert.throws(() => compiled({ ...settings, vary: "friction_angle" }), /expected KEY=V1,V2/);
assert.deepEqual(JOB_TYPE.settings.filter((s) => s.required).map((s) => s.key), ["scene", "vary", "out"]);

console.log(JSON.stringify(tasks.map((t) => ({ name: t.name, args: t.commands[0].parameters.args }))));
