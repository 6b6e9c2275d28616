// The page tests/test_web.py drives in headless Chromium: renders an exported .glb as EEVEE does for the
// test's scene (the exported camera, one sun, a uniform world) into an RGBA32F render target (no output
// transform, no MSAA, a fixed size) and evaluates the shading functions at given inputs (the numpy twins'
// check).  Not part of the viewer.

import * as THREE from 'three';
import { loadSkinScene } from './skin_scene.js';
import { blenderSun, blenderWorld, DEBUG_BREAKS } from './SkinMaterial.js';
import { SKIN_GLSL_FUNCTIONS } from './skin_glsl.js';

const canvas = document.createElement( 'canvas' );
document.body.appendChild( canvas );
const renderer = new THREE.WebGLRenderer( { canvas, antialias: false, preserveDrawingBuffer: true } );
renderer.shadowMap.enabled = true;
renderer.shadowMap.type = THREE.PCFShadowMap;

function readTarget( target, width, height ) {
	const pixels = new Float32Array( width * height * 4 );
	renderer.readRenderTargetPixels( target, 0, 0, width, height, pixels );
	return pixels; // rows from the bottom, as Blender's
}

function toBase64( floats ) {
	const bytes = new Uint8Array( floats.buffer );
	let text = '';
	for ( let i = 0; i < bytes.length; i += 0x8000 ) text += String.fromCharCode.apply( null, bytes.subarray( i, i + 0x8000 ) );
	return btoa( text );
}

let loaded = null;

// spec: {model, size, sun: {direction (glTF, towards the sun), strength, color, angle, shadow},
// world: [r, g, b] radiance, controls: {name: value}, look, debugBreak, frames (timed repeats)}.
window.renderCase = async function ( spec ) {
	if ( ! loaded || loaded.url !== spec.model ) loaded = { url: spec.model, ...( await loadSkinScene( spec.model ) ) };
	const { scene, camera, skinMeshes, notes } = loaded;
	const size = spec.size;
	renderer.setPixelRatio( 1 );
	renderer.setSize( size, size, false );
	for ( const old of scene.children.filter( ( o ) => o.userData.checkLight ) ) scene.remove( old );
	const sun = blenderSun( new THREE.Color( ...( spec.sun.color || [ 1, 1, 1 ] ) ), spec.sun.strength, spec.sun.angle );
	const direction = new THREE.Vector3( ...spec.sun.direction ).normalize();
	const box = new THREE.Box3().setFromObject( scene );
	const centre = box.getCenter( new THREE.Vector3() );
	const radius = box.getBoundingSphere( new THREE.Sphere() ).radius;
	sun.position.copy( centre ).addScaledVector( direction, 2 * radius );
	sun.target.position.copy( centre );
	sun.castShadow = !! spec.sun.shadow;
	sun.shadow.mapSize.set( 2048, 2048 );
	Object.assign( sun.shadow.camera, { left: - radius, right: radius, top: radius, bottom: - radius, near: 0.01, far: 4 * radius } );
	sun.shadow.bias = - 0.0005;
	sun.shadow.normalBias = 0.002 * radius;
	sun.shadow.camera.updateProjectionMatrix();
	sun.userData.checkLight = sun.target.userData.checkLight = true;
	scene.add( sun, sun.target );
	const world = blenderWorld( spec.world );
	world.userData.checkLight = true;
	scene.add( world );
	for ( const mesh of skinMeshes ) {
		const material = mesh.material;
		material.uniforms.debugBreak.value = DEBUG_BREAKS[ spec.debugBreak || 'none' ];
		for ( const [ name, value ] of Object.entries( spec.controls || {} ) ) material.setControl( name, value );
		material.look = spec.look || 'AUTO'; // each case says its look: none left from the one before
	}
	camera.aspect = 1;
	camera.updateProjectionMatrix();
	const target = new THREE.WebGLRenderTarget( size, size, { type: THREE.FloatType, format: THREE.RGBAFormat, samples: 0,
		minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: true } );
	scene.background = null;
	renderer.setClearColor( new THREE.Color( ...spec.world ), 1 );
	renderer.setRenderTarget( target );
	renderer.render( scene, camera );
	const times = [];
	for ( let i = 0; i < ( spec.frames || 0 ); i ++ ) {
		const start = performance.now();
		renderer.render( scene, camera );
		renderer.getContext().finish();
		times.push( performance.now() - start );
	}
	const color = readTarget( target, size, size );
	// The skin's pixels: the skin meshes white, everything else black (occluders still occlude).
	const saved = new Map();
	scene.traverse( ( o ) => { if ( o.isMesh ) { saved.set( o, o.material ); o.material = new THREE.MeshBasicMaterial( { color: skinMeshes.includes( o ) ? 0xffffff : 0x000000 } ); } } );
	renderer.setClearColor( 0x000000, 1 );
	renderer.render( scene, camera );
	const mask = readTarget( target, size, size );
	for ( const [ o, m ] of saved ) o.material = m;
	renderer.setRenderTarget( null );
	target.dispose();
	return { color: toBase64( color ), mask: toBase64( mask ), size, notes, times };
};

// Evaluates the shading functions of skin_glsl.js at the inputs `values` (n x 4 floats) for `mode`:
// 'lut' (N.L, curvature /mm) -> D rgb;
// 'specular' (light direction xyz, roughness) with `extra` (view direction xyz, -) in the frame of N = +Z ->
// (physical specular, world specular); 'wrap' (N.L, wrap, scatter width) -> rgb; 'transmittance' (mm) -> rgb.
// The directions come from the caller (float64 rounded to float32): built here with GLSL's sin and cos
// they were off by SwiftShader's approximations (2e-4), which the Fresnel at small V.H amplifies to 3e-3.
// 'thickness' (u, v) in glTF's uv on the skin material `model`'s own thickness map, decode and profile
// -> (transmittance rgb, mm): the schema 2 path from the extras to the light through a thin part.
window.probe = async function ( { mode, values, extra, lutUrl, lutSize, lutMinRadiusMm, variances, weights, model } ) {
	const count = values.length / 4;
	const width = Math.min( count, 256 ), height = Math.ceil( count / width );
	const texture = ( floats ) => {
		const data = new Float32Array( width * height * 4 );
		if ( floats ) data.set( floats );
		const t = new THREE.DataTexture( data, width, height, THREE.RGBAFormat, THREE.FloatType );
		t.needsUpdate = true;
		return t;
	};
	const inputs = texture( values ), extras = texture( extra );
	let lut = null;
	if ( mode === 'lut' ) {
		const { loadDataTexture } = await import( './SkinMaterial.js' );
		lut = await loadDataTexture( lutUrl, { table: true } );
	}
	let thickness = null, decode = new THREE.Vector3(), scale = 1, report = null;
	if ( mode === 'thickness' ) {
		const { skinMeshes, notes } = await loadSkinScene( model );
		const skin = skinMeshes[ 0 ].material;
		const u = skin.uniforms;
		thickness = u.thicknessMap.value;
		decode = u.thicknessDecode.value;
		scale = u.scatterScale.value;
		variances = u.variances.value.slice( 0, u.gaussianCount.value );
		weights = u.weights.value.slice( 0, u.gaussianCount.value ).map( ( w ) => w.toArray() );
		report = { notes, decode: decode.toArray(), defined: 'SKIN_THICKNESS_MAP' in skin.defines, gaussians: variances.length };
		if ( ! thickness ) return { values: null, ...report };
	}
	const modes = { lut: 0, specular: 1, wrap: 2, transmittance: 3, thickness: 4 };
	const material = new THREE.ShaderMaterial( {
		glslVersion: THREE.GLSL3,
		uniforms: { inputs: { value: inputs }, extras: { value: extras }, thicknessMap: { value: thickness },
			thicknessDecode: { value: decode }, scatterScale: { value: scale }, lut: { value: lut }, lutSize: { value: new THREE.Vector2( ...( lutSize || [ 2, 2 ] ) ) },
			lutMinRadiusMm: { value: lutMinRadiusMm || 1 }, mode: { value: modes[ mode ] },
			variances: { value: ( variances || [] ).concat( new Array( 8 ).fill( 1 ) ).slice( 0, 8 ) },
			weights: { value: ( weights || [] ).map( ( w ) => new THREE.Vector3( ...w ) ).concat( new Array( 8 ).fill( 0 ).map( () => new THREE.Vector3() ) ).slice( 0, 8 ) },
			count: { value: ( variances || [] ).length } },
		vertexShader: 'void main() { gl_Position = vec4( position.xy * 2.0, 0.0, 1.0 ); }',
		fragmentShader: `precision highp float;
${SKIN_GLSL_FUNCTIONS}
uniform sampler2D inputs; uniform sampler2D extras; uniform sampler2D thicknessMap; uniform vec3 thicknessDecode;
uniform float scatterScale; uniform sampler2D lut; uniform vec2 lutSize; uniform float lutMinRadiusMm; uniform int mode;
uniform float variances[ SKIN_MAX_GAUSSIANS ]; uniform vec3 weights[ SKIN_MAX_GAUSSIANS ]; uniform int count;
out vec4 result;
void main() {
	vec4 x = texelFetch( inputs, ivec2( gl_FragCoord.xy ), 0 );
	vec4 e = texelFetch( extras, ivec2( gl_FragCoord.xy ), 0 );
	vec3 value = vec3( 0.0 );
	if ( mode == 0 ) {
		value = skinLutTaps( lut, lutSize, x.x, skinLutRow( x.y, lutMinRadiusMm, lutSize.y ) );
	} else if ( mode == 1 ) {
		vec3 n = vec3( 0.0, 0.0, 1.0 );
		value = vec3( skinPhysicalSpecular( n, e.xyz, x.xyz, x.w, 0.0, 1.0, 0.0 ), skinWorldSpecular( e.z, x.w, 0.0, 1.0 ), 0.0 );
	} else if ( mode == 2 ) {
		value = skinWrapDiffuse( x.x, x.y, x.z, vec3( 0.15, 0.0, 0.0 ) );
	} else if ( mode == 3 ) {
		value = skinTransmittance( x.x, variances, weights, count );
	} else {
		// As the material's fragment shader reads it (SkinMaterial.js, SKIN_THICKNESS_MAP).
		float mm = skinThicknessMm( skinMap( thicknessMap, x.xy ).r, thicknessDecode );
		result = vec4( skinTransmittance( mm / scatterScale, variances, weights, count ), mm );
		return;
	}
	result = vec4( value, 1.0 );
}`,
	} );
	const quad = new THREE.Mesh( new THREE.PlaneGeometry( 1, 1 ), material );
	const scene = new THREE.Scene();
	scene.add( quad );
	const target = new THREE.WebGLRenderTarget( width, height, { type: THREE.FloatType, samples: 0,
		minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter } );
	renderer.setRenderTarget( target );
	renderer.render( scene, new THREE.Camera() );
	const out = readTarget( target, width, height );
	renderer.setRenderTarget( null );
	target.dispose();
	return { values: toBase64( out.slice( 0, count * 4 ) ), ...report };
};

window.checkReady = true;
