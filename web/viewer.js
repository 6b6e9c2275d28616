// The viewer page: open an exported .glb (file picker, drag and drop, ?model=), orbit, move the key light,
// switch the look, the live controls as sliders, the frame time (CPU time between frames: WebGL has no
// portable GPU timer).  Bad input is said on the page (item 7 of issue 26).

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { loadSkinScene, frameCamera } from './skin_scene.js';
import { blenderSun, blenderWorld, CONTROLS } from './SkinMaterial.js';

const renderer = new THREE.WebGLRenderer( { antialias: true } );
renderer.setPixelRatio( window.devicePixelRatio );
renderer.setSize( window.innerWidth, window.innerHeight );
renderer.shadowMap.enabled = true;
document.body.appendChild( renderer.domElement );
const notes = document.getElementById( 'notes' );
const sun = blenderSun( 0xffffff, 3.0 );
sun.castShadow = true;
sun.shadow.mapSize.set( 2048, 2048 );
const WORLD_RADIANCE = [ 0.05, 0.05, 0.05 ];
const world = blenderWorld( WORLD_RADIANCE );
let current = null, camera = null, orbit = null;

// Skin output on screen goes through three's output transform (sRGB); the test page renders linear.
async function open( url ) {
	notes.textContent = '';
	let loaded;
	try {
		loaded = await loadSkinScene( url, { outputTransform: true } );
	} catch ( error ) {
		notes.textContent = `cannot show ${url}: ${error.message}`;
		window.viewerState = { opened: false, materials: [], notes: notes.textContent };
		return;
	}
	if ( current ) current.scene.removeFromParent();
	current = loaded;
	current.scene.add( sun, sun.target, world );
	// The uniform world behind the model, as EEVEE shows it (linear radiance: three converts the clear colour
	// to the canvas's sRGB; the glTF scene is a Group, whose background three would not draw).
	renderer.setClearColor( new THREE.Color( ...WORLD_RADIANCE ), 1 );
	const box = new THREE.Box3().setFromObject( current.scene );
	const sphere = box.getBoundingSphere( new THREE.Sphere() );
	Object.assign( sun.shadow.camera, { left: - sphere.radius, right: sphere.radius, top: sphere.radius, bottom: - sphere.radius, near: 0.01, far: 4 * sphere.radius } );
	sun.shadow.camera.updateProjectionMatrix();
	sun.target.position.copy( sphere.center );
	camera = current.camera || frameCamera( current.scene, innerWidth / innerHeight );
	camera.aspect = innerWidth / innerHeight;
	camera.updateProjectionMatrix();
	orbit = new OrbitControls( camera, renderer.domElement );
	// Orbit about the point ahead of the camera nearest the scene's centre: the exported view stays as it is
	// (a target off the camera's axis would turn the camera towards it).
	const ahead = camera.getWorldDirection( new THREE.Vector3() );
	const distance = Math.max( sphere.center.clone().sub( camera.position ).dot( ahead ), sphere.radius );
	orbit.target.copy( camera.position ).addScaledVector( ahead, distance );
	orbit.update();
	notes.textContent = current.notes.join( '\n' ) || ( current.skinMeshes.length ? '' : 'no skin material in this file' );
	buildControls();
	placeSun();
	// What a test reads back (tests/test_web.py): the note shown and each mesh's material.
	const materials = [];
	current.scene.traverse( ( o ) => { if ( o.isMesh ) materials.push( { mesh: o.name, type: o.material.type } ); } );
	window.viewerState = { opened: true, materials, notes: notes.textContent, frames: 0 };
}

function placeSun() {
	if ( ! current ) return;
	const a = THREE.MathUtils.degToRad( + document.getElementById( 'azimuth' ).value );
	const e = THREE.MathUtils.degToRad( + document.getElementById( 'elevation' ).value );
	const radius = new THREE.Box3().setFromObject( current.scene ).getBoundingSphere( new THREE.Sphere() ).radius;
	sun.position.copy( sun.target.position ).add( new THREE.Vector3( Math.sin( a ) * Math.cos( e ), Math.sin( e ), Math.cos( a ) * Math.cos( e ) ).multiplyScalar( 2 * radius ) );
}

function buildControls() {
	const box = document.getElementById( 'controls' );
	box.innerHTML = '';
	const materials = [ ...new Set( current.skinMeshes.map( ( m ) => m.material ) ) ];
	if ( ! materials.length ) return;
	for ( const [ name, fallback ] of Object.entries( CONTROLS ) ) {
		if ( Array.isArray( fallback ) ) continue; // colours stay as exported
		const value = materials[ 0 ].getControl( name );
		const label = document.createElement( 'label' );
		const max = name === 'Penumbra Width' ? 100 : ( name === 'Scatter Scale' ? 5 : 1 );
		label.innerHTML = `${name} <input type="range" min="0" max="${max}" step="${max / 500}" value="${value}"> <span>${value.toFixed( 3 )}</span>`;
		const input = label.querySelector( 'input' ), shown = label.querySelector( 'span' );
		input.addEventListener( 'input', () => { for ( const m of materials ) m.setControl( name, + input.value ); shown.textContent = ( + input.value ).toFixed( 3 ); } );
		box.appendChild( label );
	}
}

document.getElementById( 'look' ).addEventListener( 'change', ( event ) => {
	if ( current ) for ( const mesh of current.skinMeshes ) mesh.material.look = event.target.value;
} );
for ( const id of [ 'azimuth', 'elevation' ] ) document.getElementById( id ).addEventListener( 'input', placeSun );
document.getElementById( 'file' ).addEventListener( 'change', ( event ) => {
	const file = event.target.files[ 0 ];
	if ( file ) openFile( file );
} );
// A dropped or picked .glb is read from a blob URL: its sidecars can only come from the server, so the page
// names each one it could not find (a .glb picked from disk has no folder the page can read).
function openFile( file ) { open( URL.createObjectURL( file ) ); }
addEventListener( 'dragover', ( e ) => e.preventDefault() );
addEventListener( 'drop', ( e ) => { e.preventDefault(); if ( e.dataTransfer.files[ 0 ] ) openFile( e.dataTransfer.files[ 0 ] ); } );
addEventListener( 'resize', () => {
	renderer.setSize( innerWidth, innerHeight );
	if ( camera ) { camera.aspect = innerWidth / innerHeight; camera.updateProjectionMatrix(); }
} );

const frame = document.getElementById( 'frame' );
let last = performance.now(), smoothed = 0;
renderer.setAnimationLoop( () => {
	if ( ! current ) return;
	renderer.render( current.scene, camera );
	const now = performance.now();
	smoothed = smoothed ? 0.9 * smoothed + 0.1 * ( now - last ) : now - last;
	last = now;
	if ( window.viewerState ) window.viewerState.frames ++;
	frame.textContent = `frame ${smoothed.toFixed( 1 )} ms (CPU time between frames)`;
} );

// ?model=URL opens a file; ?azimuth= and ?elevation= (degrees) place the key light, ?shadow=0 turns its
// shadow off (evaluation.web_head shows the viewer in the view and light of an EEVEE frame).
const params = new URLSearchParams( location.search );
for ( const id of [ 'azimuth', 'elevation' ] ) if ( params.has( id ) ) document.getElementById( id ).value = params.get( id );
if ( params.get( 'shadow' ) === '0' ) sun.castShadow = false;
const model = params.get( 'model' );
if ( model ) open( model );
window.viewerReady = true;
