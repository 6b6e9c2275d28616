#!/usr/bin/env node
// Runs the Khronos glTF Validator (npm package gltf-validator) on a .glb or .gltf file and prints
// its report as JSON on stdout (the validator's own report object: issues.numErrors, numWarnings,
// numInfos, numHints, messages, validatorVersion ...).  External resources (a .gltf's .bin and
// images) are read from beside the file.
//
//   node tests/tools/gltf_validate.js VALIDATOR_PACKAGE_DIR FILE
//
// VALIDATOR_PACKAGE_DIR is the installed package, e.g. .venv/node/node_modules/gltf-validator
// (./run setup installs it there).  Exit status 0 when the validator ran (whatever it found),
// 2 when it could not run.
"use strict";

const fs = require("fs");
const path = require("path");

const [packageDir, file] = process.argv.slice(2);
if (!packageDir || !file) {
    console.error("usage: node gltf_validate.js VALIDATOR_PACKAGE_DIR FILE");
    process.exit(2);
}

let validator;
try {
    validator = require(path.resolve(packageDir));
} catch (error) {
    console.error(`cannot load the glTF validator from ${packageDir}: ${error}`);
    process.exit(2);
}

const fullPath = path.resolve(file);
const data = new Uint8Array(fs.readFileSync(fullPath));
validator
    .validateBytes(data, {
        uri: path.basename(fullPath),
        maxIssues: 1000,
        externalResourceFunction: (uri) =>
            new Promise((resolve, reject) => {
                const resource = path.resolve(path.dirname(fullPath), decodeURIComponent(uri));
                fs.readFile(resource, (error, bytes) => (error ? reject(error.toString()) : resolve(new Uint8Array(bytes))));
            }),
    })
    .then((report) => {
        process.stdout.write(JSON.stringify(report) + "\n");
    })
    .catch((error) => {
        console.error(`the glTF validator failed on ${fullPath}: ${error}`);
        process.exit(2);
    });
