// Loading an exported .glb with its skin materials: shared by the viewer (viewer.html) and the test page
// (check.html).  Returns the scene, the exported camera and every note the page must show (item 7 of
// issue 26: no extras, a missing sidecar, a schema too new).

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { SkinMaterial, SkinSchemaError, useSkinMaterial } from './SkinMaterial.js';

export async function loadSkinScene( url, { baseUrl, outputTransform = false } = {} ) {
	const loader = new GLTFLoader();
	const gltf = await loader.loadAsync( url );
	const notes = [];
	const skinMeshes = [];
	const materials = new Map(); // glTF material index -> SkinMaterial or the loader's material
	const definitions = gltf.parser.json.materials || [];
	for ( let index = 0; index < definitions.length; index ++ ) {
		let material;
		try {
			material = await SkinMaterial.fromGltf( gltf, index, { baseUrl: baseUrl ?? url.replace( /[^/]*$/, '' ), outputTransform } );
		} catch ( error ) {
			if ( error instanceof SkinSchemaError ) throw error; // refused: the page says why
			throw error;
		}
		if ( material.userData.skinNote ) notes.push( material.userData.skinNote );
		materials.set( index, material );
	}
	gltf.scene.traverse( ( object ) => {
		if ( ! object.isMesh ) return;
		const association = gltf.parser.associations.get( object.material );
		const index = association ? association.materials : undefined;
		const material = materials.get( index );
		if ( material && material.isSkinMaterial ) {
			useSkinMaterial( object, material );
			skinMeshes.push( object );
		}
		object.castShadow = true;
		object.receiveShadow = true;
	} );
	for ( const material of materials.values() ) {
		if ( material.isSkinMaterial ) notes.push( ...material.notes.map( ( n ) => `${material.name}: ${n}` ) );
	}
	const camera = gltf.cameras && gltf.cameras.length ? gltf.cameras[ 0 ] : null;
	if ( ! camera ) notes.push( 'the file has no camera: the viewer frames the scene itself' );
	return { gltf, scene: gltf.scene, camera, skinMeshes, notes };
}

// A camera looking at `object`'s bounding box when the file has none.
export function frameCamera( object, aspect ) {
	const box = new THREE.Box3().setFromObject( object );
	const sphere = box.getBoundingSphere( new THREE.Sphere() );
	const camera = new THREE.PerspectiveCamera( 35, aspect, sphere.radius / 100, sphere.radius * 100 );
	camera.position.copy( sphere.center ).add( new THREE.Vector3( 0, 0, sphere.radius * 3.2 ) );
	camera.lookAt( sphere.center );
	return camera;
}
