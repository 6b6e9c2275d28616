// The page tests/test_web.py drives in headless Chromium: renders an exported .glb as EEVEE does for the
// test's scene (the exported camera, one sun, a uniform world) into an RGBA32F render target (no output
// transform, no MSAA, a fixed size) and evaluates the shading functions at given inputs (the numpy twins'
// check).  Not part of the viewer.

import * as THREE from 'three';
import { loadSkinScene } from './skin_scene.js';
import { blenderSun, blenderWorld, DEBUG_BREAKS, loadDataTexture, toHalfFloats } from './SkinMaterial.js';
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
	// `sun.split` n: the sun as n suns of a n-th of its strength (the same light: the loops over lights must
	// sum them); `zeroLights`: a point and a spot light of no power besides (their slots in the loops).
	for ( let k = 1; k < ( spec.sun.split || 1 ); k ++ ) {
		const twin = sun.clone();
		twin.castShadow = false;
		twin.target = sun.target;
		twin.userData.checkLight = true;
		scene.add( twin );
	}
	sun.intensity = spec.sun.strength / ( spec.sun.split || 1 );
	for ( const twin of scene.children.filter( ( o ) => o.isDirectionalLight && o !== sun && o.userData.checkLight ) ) twin.intensity = sun.intensity;
	if ( spec.zeroLights ) {
		const point = new THREE.PointLight( 0xffffff, 0 ), spot = new THREE.SpotLight( 0xffffff, 0 );
		point.position.copy( centre ).addScaledVector( direction, 3 * radius );
		spot.position.copy( point.position );
		spot.target = sun.target;
		point.userData.checkLight = spot.userData.checkLight = true;
		scene.add( point, spot );
	}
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
window.probe = async function ( { mode, values, extra, lutUrl, lutSize, lutMinRadiusMm, transmission, meanDistanceMm, model } ) {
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
	if ( mode === 'lut' || mode === 'lut_filtered' ) {
		const { loadDataTexture } = await import( './SkinMaterial.js' );
		lut = await loadDataTexture( lutUrl, { table: true } );
	}
	let thickness = null, decode = new THREE.Vector3(), scale = 1, report = null;
	// The transmittance model: the caller's (extras.transmission and the profile's mean distance) or, for
	// 'thickness', the skin material's own uniforms.
	let tail = new Array( 5 ).fill( 0 ).map( () => new THREE.Vector3() ), tailModel = new THREE.Vector4( 4, 0.5, 0.9, 0 );
	let mean = new THREE.Vector3( 1, 1, 1 );
	if ( transmission ) {
		const { transmissionTailOf } = await import( './SkinMaterial.js' );
		tail = transmissionTailOf( transmission );
		tailModel.set( transmission.code_mm, ...transmission.albedo_range, 0 );
		mean.set( ...meanDistanceMm );
	}
	if ( mode === 'thickness' ) {
		const { skinMeshes, notes } = await loadSkinScene( model );
		const skin = skinMeshes[ 0 ].material;
		const u = skin.uniforms;
		thickness = u.thicknessMap.value;
		decode = u.thicknessDecode.value;
		scale = u.scatterScale.value;
		tail = u.transmissionTail.value;
		tailModel = u.transmissionModel.value;
		mean = u.meanDistanceMm.value;
		report = { notes, decode: decode.toArray(), defined: 'SKIN_THICKNESS_MAP' in skin.defines,
			model: tailModel.toArray(), meanDistanceMm: mean.toArray() };
		if ( ! thickness ) return { values: null, ...report };
	}
	// 'softened' (u, v, which normal 0-2) on the skin material `model`'s own packed softened normals, level 0
	// -> the tangent-space normal (rgb * 2 - 1) as the material decodes it.
	let redGreen = null, blueGreenZ = null;
	if ( mode === 'softened' ) {
		const { skinMeshes } = await loadSkinScene( model );
		const u = skinMeshes[ 0 ].material.uniforms;
		[ redGreen, blueGreenZ ] = [ u.softenedRedGreen.value, u.softenedBlueGreenZ.value ];
		if ( ! redGreen ) return { values: null, packed: false };
	}
	const modes = { lut: 0, specular: 1, wrap: 2, transmittance: 3, thickness: 4, lut_filtered: 5, softened: 6 };
	const material = new THREE.ShaderMaterial( {
		glslVersion: THREE.GLSL3,
		uniforms: { inputs: { value: inputs }, extras: { value: extras }, thicknessMap: { value: thickness },
			thicknessDecode: { value: decode }, scatterScale: { value: scale }, lut: { value: lut }, lutSize: { value: new THREE.Vector2( ...( lutSize || [ 2, 2 ] ) ) },
			lutMinRadiusMm: { value: lutMinRadiusMm || 1 }, mode: { value: modes[ mode ] },
			redGreen: { value: redGreen }, blueGreenZ: { value: blueGreenZ },
			transmissionTail: { value: tail }, transmissionModel: { value: tailModel }, meanDistanceMm: { value: mean } },
		vertexShader: 'void main() { gl_Position = vec4( position.xy * 2.0, 0.0, 1.0 ); }',
		fragmentShader: `precision highp float;
${SKIN_GLSL_FUNCTIONS}
uniform sampler2D inputs; uniform sampler2D extras; uniform sampler2D thicknessMap; uniform vec3 thicknessDecode;
uniform float scatterScale; uniform sampler2D lut; uniform vec2 lutSize; uniform float lutMinRadiusMm; uniform int mode;
uniform vec3 transmissionTail[ SKIN_TAIL_TERMS ]; uniform vec4 transmissionModel; uniform vec3 meanDistanceMm;
uniform sampler2D redGreen; uniform sampler2D blueGreenZ;
out vec4 result;
void main() {
	vec4 x = texelFetch( inputs, ivec2( gl_FragCoord.xy ), 0 );
	vec4 e = texelFetch( extras, ivec2( gl_FragCoord.xy ), 0 );
	vec3 value = vec3( 0.0 );
	if ( mode == 0 ) {
		value = skinLutTaps( lut, lutSize, x.x, skinLutRow( x.y, lutMinRadiusMm, lutSize.y ) );
	} else if ( mode == 6 ) {
		vec3 normals[ 3 ];
		skinSoftenedNormals( textureLod( redGreen, x.xy, 0.0 ), textureLod( blueGreenZ, x.xy, 0.0 ), normals[ 0 ], normals[ 1 ], normals[ 2 ] );
		value = normals[ int( x.z ) ];
	} else if ( mode == 5 ) { // the sampler's bilinear (the material's path where the device filters float32)
		value = skinLutFiltered( lut, lutSize, x.x, skinLutRow( x.y, lutMinRadiusMm, lutSize.y ) );
	} else if ( mode == 1 ) {
		vec3 n = vec3( 0.0, 0.0, 1.0 );
		value = vec3( skinPhysicalSpecular( n, e.xyz, x.xyz, x.w, 0.0, 1.0, 0.0 ), skinWorldSpecular( e.z, x.w, 0.0, 1.0 ), 0.0 );
	} else if ( mode == 2 ) {
		value = skinWrapDiffuse( x.x, x.y, x.z, vec3( 0.15, 0.0, 0.0 ) );
	} else if ( mode == 3 ) {
		// x = (code, albedo rgb), e.x the Scatter Scale.
		value = skinTransmittance( x.x, x.yzw, e.x, meanDistanceMm, transmissionModel, transmissionTail );
	} else {
		// As the material's fragment shader reads it (SkinMaterial.js, SKIN_THICKNESS_MAP).
		float mm = skinThicknessMm( skinMap( thicknessMap, x.xy ).r, thicknessDecode );
		// At albedo 0.8 (core.transmission.DEFAULT_ALBEDO) and the material's Scatter Scale.
		float code = skinThicknessCode( skinMap( thicknessMap, x.xy ).r, thicknessDecode, transmissionModel.x );
		result = vec4( skinTransmittance( code, vec3( 0.8 ), scatterScale, meanDistanceMm, transmissionModel, transmissionTail ), mm );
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
	return { values: toBase64( out.slice( 0, count * 4 ) ), floatLinear: renderer.extensions.has( 'OES_texture_float_linear' ), ...report };
};

// Cost (issue 26, item 5), in one page and one run: frame times of the skin material against three's
// MeshStandardMaterial (the export's albedo and normal maps, roughness 0.45, metalness 0) and the loader's own
// material, on the same meshes, camera, sun (with its shadow, as the viewer has it) and world, into one
// RGBA8 target of size^2 (a canvas's format).  Rounds alternate the materials so that a drift of the shared
// CPU reaches all of them; each frame is timed from render() to a 1-pixel read back (the GPU process's work
// done: on SwiftShader that is CPU time, there is no GPU timer query).  Returns per material the times
// (ms) and its fragment shader as ANGLE translated it (WEBGL_debug_shaders), and the skin's share of the
// frame.  spec: {model, size, zoom (the exported camera's), rounds, framesPerRound, sun, world}.
window.benchCost = async function ( spec ) {
	// three deletes each shader once its program is linked: keep the translated fragment sources first.
	const gl = renderer.getContext();
	const debug = gl.getExtension( 'WEBGL_debug_shaders' );
	const fragmentOf = new Map(), translatedOf = new Map(), fragments = new Set();
	const { createShader, attachShader, deleteShader } = gl;
	gl.createShader = function ( type ) { const shader = createShader.call( gl, type ); if ( type === gl.FRAGMENT_SHADER ) fragments.add( shader ); return shader; };
	gl.attachShader = function ( program, shader ) { if ( fragments.has( shader ) ) fragmentOf.set( program, shader ); return attachShader.call( gl, program, shader ); };
	gl.deleteShader = function ( shader ) { if ( debug && fragments.has( shader ) ) translatedOf.set( shader, debug.getTranslatedShaderSource( shader ) ); return deleteShader.call( gl, shader ); };
	const { scene, camera, skinMeshes } = await loadSkinScene( spec.model );
	const size = spec.size;
	renderer.setPixelRatio( 1 );
	renderer.setSize( size, size, false );
	const sun = blenderSun( new THREE.Color( 1, 1, 1 ), spec.sun.strength, spec.sun.angle );
	const direction = new THREE.Vector3( ...spec.sun.direction ).normalize();
	const sphere = new THREE.Box3().setFromObject( scene ).getBoundingSphere( new THREE.Sphere() );
	sun.position.copy( sphere.center ).addScaledVector( direction, 2 * sphere.radius );
	sun.target.position.copy( sphere.center );
	sun.castShadow = true;
	sun.shadow.mapSize.set( 2048, 2048 );
	Object.assign( sun.shadow.camera, { left: - sphere.radius, right: sphere.radius, top: sphere.radius, bottom: - sphere.radius, near: 0.01, far: 4 * sphere.radius } );
	sun.shadow.camera.updateProjectionMatrix();
	scene.add( sun, sun.target, blenderWorld( spec.world ) );
	camera.aspect = 1;
	camera.zoom = spec.zoom || 1;
	camera.updateProjectionMatrix();
	const target = new THREE.WebGLRenderTarget( size, size, { samples: 0, depthBuffer: true } );
	renderer.setRenderTarget( target );
	renderer.setClearColor( new THREE.Color( ...spec.world ), 1 );
	const pixel = new Uint8Array( 4 );
	const skin = skinMeshes.map( ( m ) => ( { mesh: m, material: m.material, hook: m.onBeforeRender } ) );
	const variants = {
		SkinMaterial: skin.map( ( s ) => [ s.material, s.hook ] ),
		MeshStandardMaterial: skin.map( ( s ) => {
			const own = s.material.userData.loaderMaterial;
			return [ new THREE.MeshStandardMaterial( { color: own.color, map: own.map, normalMap: own.normalMap,
				normalScale: own.normalScale, roughness: 0.45, metalness: 0 } ), () => {} ];
		} ),
		loader: skin.map( ( s ) => [ s.material.userData.loaderMaterial, () => {} ] ),
	};
	renderer.render( scene, camera ); // the skin's first frame fits its textures to the device (useSkinMaterial)
	// `variants` {name: {defines: {define: value or null (removed)}, uniforms: {name: number}, softened: 'separate'
	// | 'separate-half'}}: the skin material with its defines changed, some uniforms its own and, with
	// `softened`, its three softened normal maps read as three textures (float32 or half floats, as before
	// they were packed), timed in the same rounds; it shares the skin's other uniforms and its per-frame hook.
	for ( const [ name, change ] of Object.entries( spec.variants || {} ) ) {
		variants[ name ] = await Promise.all( skin.map( async ( s ) => {
			const material = s.material.clone();
			material.onBeforeCompile = s.material.onBeforeCompile;
			material.uniforms = { ...s.material.uniforms };
			material.defines = { ...s.material.defines };
			for ( const [ key, value ] of Object.entries( change.defines || {} ) ) {
				if ( value === null ) delete material.defines[ key ]; else material.defines[ key ] = value;
			}
			for ( const [ key, value ] of Object.entries( change.uniforms || {} ) ) material.uniforms[ key ] = { value };
			if ( change.softened ) {
				const urls = s.material.userData.softenedUrls;
				const maps = await Promise.all( urls.map( ( url ) => loadDataTexture( url, { mipmapped: true } ) ) );
				if ( change.softened === 'separate-half' ) maps.forEach( toHalfFloats );
				[ 'softenedRed', 'softenedGreen', 'softenedBlue' ].forEach( ( key, i ) => { material.uniforms[ key ] = { value: maps[ i ] }; } );
				delete material.defines.SKIN_SOFTENED_PACKED;
			}
			return [ material, s.hook ];
		} ) );
	}
	const use = ( name ) => skin.forEach( ( s, i ) => { [ s.mesh.material, s.mesh.onBeforeRender ] = variants[ name ][ i ]; } );
	const frame = () => {
		const start = performance.now();
		renderer.render( scene, camera );
		renderer.readRenderTargetPixels( target, 0, 0, 1, 1, pixel );
		return performance.now() - start;
	};
	const times = Object.fromEntries( Object.keys( variants ).map( ( name ) => [ name, [] ] ) );
	for ( let round = -2; round < spec.rounds; round ++ ) { // two rounds of warming up (compiles, uploads)
		for ( const name of Object.keys( variants ) ) {
			use( name );
			frame();
			for ( let i = 0; i < spec.framesPerRound; i ++ ) {
				const ms = frame();
				if ( round >= 0 ) times[ name ].push( ms );
			}
		}
	}
	// Each material's fragment shader as the driver got it.
	const sources = {};
	for ( const name of Object.keys( variants ) ) {
		use( name );
		const program = renderer.properties.get( skin[ 0 ].mesh.material ).currentProgram;
		const fragment = fragmentOf.get( program.program );
		sources[ name ] = { translated: translatedOf.get( fragment ) ?? ( debug && fragment ? debug.getTranslatedShaderSource( fragment ) : null ),
			type: skin[ 0 ].mesh.material.type };
	}
	Object.assign( gl, { createShader, attachShader, deleteShader } );
	// The skin's share of the frame: its meshes white, the rest black.
	use( 'SkinMaterial' );
	const saved = new Map();
	scene.traverse( ( o ) => { if ( o.isMesh ) { saved.set( o, [ o.material, o.onBeforeRender ] ); o.material = new THREE.MeshBasicMaterial( { color: skinMeshes.includes( o ) ? 0xffffff : 0x000000 } ); o.onBeforeRender = () => {}; } } );
	renderer.setClearColor( 0x000000, 1 );
	renderer.render( scene, camera );
	const mask = new Uint8Array( size * size * 4 );
	renderer.readRenderTargetPixels( target, 0, 0, size, size, mask );
	let covered = 0;
	for ( let i = 0; i < size * size; i ++ ) covered += mask[ i * 4 ] > 127 ? 1 : 0;
	for ( const [ o, [ m, hook ] ] of saved ) { o.material = m; o.onBeforeRender = hook; }
	renderer.setRenderTarget( null );
	target.dispose();
	return { times, sources, share: covered / ( size * size ), size, model: skin.map( ( s ) => s.material.uniforms.skinModel.value ) };
};

window.checkReady = true;
