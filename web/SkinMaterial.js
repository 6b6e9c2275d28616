// A three.js skin material that renders what the Skin Shading extension's EEVEE material renders, from the
// glTF export's `extras.skin_shading` (schema 1 and 2, skin_shading/blender/gltf.py) and its sidecar maps.
//
// Why a ShaderMaterial (with `lights: true`) and not onBeforeCompile on MeshPhysicalMaterial: the skin's
// composition needs each light's visibility apart from its colour (the penumbra LUT reads it, and the EEVEE
// material estimates one visibility from its Lambert lighting), and one light loop must see every light
// before the per-light terms (the estimate is a sum over lights).  three's RE_Direct hook gets the colour
// already multiplied by the shadow, one light at a time; patching that out of the physical material's
// chunks would depend on their text from release to release.  The ShaderMaterial still takes three's own
// light uniforms and shadow maps (its chunks lights_pars_begin and shadowmap_pars_*), so any three scene's
// lights and shadows reach it.
//
// Units (Blender's carried over; see blenderSun / blenderPoint / blenderSpot): a three DirectionalLight of
// intensity E is a Blender sun of strength E (irradiance, W/m^2); a PointLight or SpotLight of intensity
// P / (4 pi) is a Blender light of power P W (decay 2, distance 0); a uniform Blender world of radiance W
// is an AmbientLight of intensity pi W.  The material computes in linear radiance, with no tone mapping
// or output transform when it renders into a render target.

import * as THREE from 'three';
import { SKIN_GLSL_FUNCTIONS } from './skin_glsl.js';
import { decodePng } from './png16.js';

export const SCHEMA_VERSIONS = [ 1, 2 ];
export const MODELS = { PRE_INTEGRATED: 0, WRAP: 1, TEXTURE_ONLY: 2 };
// The plan's level of detail (skin_shading/core/effects.py DEFAULT_LOD_PIXELS): below this projected
// size (pixels across the object's bounding sphere) the pre-integrated look gives way to wrap lighting.
export const DEFAULT_LOD_PIXELS = 96.0;
// The mix group's terminator width (node_groups/skin_light_mix.py's Terminator Width default).
const TERMINATOR_WIDTH = 0.15;
// The far side's irradiance wrap (core/transmission.py DEFAULT_WRAP).
const TRANSMISSION_WRAP = 0.3;
// A Blender sun's default angle (radians): its angular radius widens the physical specular.
const DEFAULT_SUN_ANGLE = 0.00918;
// Debug switches used only by tests/test_web.py to check that its comparisons can fail.
export const DEBUG_BREAKS = { none: 0, lut: 1, red_detailed: 2 };

// The live controls of the Blender material (node_groups/skin_material.py CONTROLS) with their defaults.
export const CONTROLS = {
	'Scatter Scale': 1.0, 'Curvature': 0.1, 'Red Softening': 1.0, 'Green Softening': 0.22,
	'Blue Softening': 0.14, 'Penumbra Width': 20.0, 'Specular Intensity': 1.0, 'Specular Roughness': 0.45,
	'Lobe Split': 0.0, 'Ambient Color': [ 0.05, 0.05, 0.05 ], 'Ambient Amount': 0.0, 'Wrap': 0.5,
	'Scatter Width': 0.3, 'Scatter Color': [ 0.15, 0.0, 0.0 ], 'Albedo': [ 0.80, 0.56, 0.47 ],
	'Specular Map': 1.0, 'Shininess Map': 1.0 / 128.0,
};
const UNIFORM_OF = {
	'Scatter Scale': 'scatterScale', 'Curvature': 'curvaturePerMm', 'Red Softening': 'softening.x',
	'Green Softening': 'softening.y', 'Blue Softening': 'softening.z', 'Penumbra Width': 'penumbraMm',
	'Specular Intensity': 'specularIntensity', 'Specular Roughness': 'specularRoughness', 'Lobe Split': 'lobeSplit',
	'Ambient Color': 'ambientColor', 'Ambient Amount': 'ambientAmount', 'Wrap': 'wrap',
	'Scatter Width': 'scatterWidth', 'Scatter Color': 'scatterColor', 'Albedo': 'albedoColor',
	'Specular Map': 'specularMap', 'Shininess Map': 'shininessMap',
};

export class SkinSchemaError extends Error {}

// -- Blender's lights in three's units ------------------------------------------------------------------

// A Blender sun of strength `strength` (W/m^2) shining along -Z of its rotation: three's DirectionalLight
// of intensity `strength` (three's Lambert is albedo / pi x irradiance, as Blender's).  `angle`: the sun's
// angular diameter (radians), which widens the physical specular.
export function blenderSun( color, strength, angle = DEFAULT_SUN_ANGLE ) {
	const light = new THREE.DirectionalLight( color, strength );
	light.userData.angularRadius = 0.5 * angle;
	return light;
}

// A Blender point light of power `power` W: radiant intensity P / (4 pi) W/sr, so that a white Lambertian
// surface at distance d facing it reflects P / (4 pi^2 d^2), as EEVEE renders it (node_groups/skin_light.py).
export function blenderPoint( color, power, radius = 0.1 ) {
	const light = new THREE.PointLight( color, power / ( 4.0 * Math.PI ), 0, 2 );
	light.userData.radius = radius;
	return light;
}

// A Blender spot light: power P as a point light's, cone `spotSize` (radians, full angle) and `blend`:
// Blender's falloff smoothstep((cos a - cos(size / 2)) / ((1 - cos(size / 2)) blend)) is three's
// smoothstep(coneCos, penumbraCos, cos a) with penumbraCos = cos(size / 2) + (1 - cos(size / 2)) blend.
export function blenderSpot( color, power, spotSize, blend, radius = 0.1 ) {
	const half = 0.5 * spotSize;
	const cosHalf = Math.cos( half );
	const penumbraCos = Math.min( cosHalf + ( 1.0 - cosHalf ) * blend, 1.0 );
	const light = new THREE.SpotLight( color, power / ( 4.0 * Math.PI ), 0, half, 0, 2 );
	light.penumbra = half > 0 ? 1.0 - Math.acos( penumbraCos ) / half : 0.0;
	light.userData.radius = radius;
	return light;
}

// A uniform Blender world of colour x strength `radiance` (linear RGB): three's AmbientLight of pi x radiance.
export function blenderWorld( radiance ) {
	const color = new THREE.Color( radiance[ 0 ], radiance[ 1 ], radiance[ 2 ] );
	const light = new THREE.AmbientLight( 0xffffff, Math.PI );
	light.color.copy( color );
	return light;
}

// -- sidecar files ------------------------------------------------------------------------------------

// Reverses the row order of a DataTexture's image ({data, width, height}, any number of channels) in place.
function flipRows( { data, height } ) {
	const stride = data.length / height;
	const row = data.slice( 0, stride );
	for ( let top = 0, bottom = height - 1; top < bottom; top ++, bottom -- ) {
		row.set( data.subarray( top * stride, ( top + 1 ) * stride ) );
		data.copyWithin( top * stride, bottom * stride, ( bottom + 1 ) * stride );
		data.set( row, bottom * stride );
	}
}

// The mip chain of float RGBA `pixels` (width x height), each level the 2 x 2 box average of the one above
// (an odd edge repeats its last texel), in float32: what EEVEE samples a minified map from (its GPU
// textures are mipmapped and read trilinearly).  Made here, not by generateMipmap, which needs a float
// colour buffer that not every WebGL 2 device has.
function floatMipmaps( pixels, width, height ) {
	const levels = [];
	let data = pixels, w = width, h = height;
	for ( ;; ) {
		levels.push( { data, width: w, height: h } );
		if ( w === 1 && h === 1 ) return levels;
		const nw = Math.max( w >> 1, 1 ), nh = Math.max( h >> 1, 1 );
		const next = new Float32Array( nw * nh * 4 );
		for ( let y = 0; y < nh; y ++ ) {
			const y0 = Math.min( 2 * y, h - 1 ), y1 = Math.min( 2 * y + 1, h - 1 );
			for ( let x = 0; x < nw; x ++ ) {
				const x0 = Math.min( 2 * x, w - 1 ), x1 = Math.min( 2 * x + 1, w - 1 );
				for ( let c = 0; c < 4; c ++ ) {
					next[ ( y * nw + x ) * 4 + c ] = 0.25 * ( data[ ( y0 * w + x0 ) * 4 + c ] + data[ ( y0 * w + x1 ) * 4 + c ]
						+ data[ ( y1 * w + x0 ) * 4 + c ] + data[ ( y1 * w + x1 ) * 4 + c ] );
				}
			}
		}
		data = next; w = nw; h = nh;
	}
}

// A float32 RGBA DataTexture of the mip chain `levels` (floatMipmaps'), read trilinearly (loadDataTexture sets
// the rest).
function mipmappedTexture( levels ) {
	const texture = new THREE.DataTexture( levels[ 0 ].data, levels[ 0 ].width, levels[ 0 ].height, THREE.RGBAFormat, THREE.FloatType );
	texture.mipmaps = levels;
	texture.flipY = false;
	texture.userData.skinMipmapped = true;
	return texture;
}

// The three softened normal maps (mipmapped RGBA float32 textures of one size, rgb = n * 0.5 + 0.5) as two
// textures, so that a pixel reads two where it read three (a trilinear fetch is most of what the skin costs
// on SwiftShader: docs/web.md): (red xy, green xy) and (blue xyz, green z); red's z is rebuilt in the shader
// as sqrt(1 - x^2 - y^2), exact for a unit normal with z >= 0.  Red is the most softened, the smoothest map,
// and its z > 0 everywhere on the demo's head (measured: 0.76 and up), where green's and blue's reach below
// 0 (-0.38, -0.59) and are kept.  Each level is packed from the maps' own levels: the box average
// commutes with taking channels, so the chain equals one built from the packed level 0.
// Null (the three kept apart) when their sizes or layouts differ.
export function packSoftenedNormals( red, green, blue ) {
	const maps = [ red, green, blue ];
	const levels = maps.map( ( t ) => t.mipmaps );
	const same = levels.every( ( l ) => l && l.length === levels[ 0 ].length && l.every( ( level, i ) =>
		level.width === levels[ 0 ][ i ].width && level.height === levels[ 0 ][ i ].height && level.data.length === level.width * level.height * 4 ) );
	if ( ! same ) return null;
	const redGreen = [], blueAndGreenZ = [];
	levels[ 0 ].forEach( ( { width, height }, i ) => {
		const [ r, g, b ] = levels.map( ( l ) => l[ i ].data );
		const first = new Float32Array( width * height * 4 ), second = new Float32Array( width * height * 4 );
		for ( let p = 0; p < width * height * 4; p += 4 ) {
			first[ p ] = r[ p ]; first[ p + 1 ] = r[ p + 1 ]; first[ p + 2 ] = g[ p ]; first[ p + 3 ] = g[ p + 1 ];
			second[ p ] = b[ p ]; second[ p + 1 ] = b[ p + 1 ]; second[ p + 2 ] = b[ p + 2 ]; second[ p + 3 ] = g[ p + 2 ];
		}
		redGreen.push( { data: first, width, height } );
		blueAndGreenZ.push( { data: second, width, height } );
	} );
	return [ redGreen, blueAndGreenZ ].map( ( chain ) => {
		const texture = mipmappedTexture( chain );
		for ( const key of [ 'colorSpace', 'premultiplyAlpha', 'generateMipmaps', 'wrapS', 'wrapT', 'minFilter', 'magFilter' ] ) texture[ key ] = red[ key ];
		texture.needsUpdate = true;
		return texture;
	} );
}

// A float32 texture's levels as half floats, in place: for a device that cannot filter float32
// (no OES_texture_float_linear) but must filter the map (WebGL 2 filters half floats everywhere).
export function toHalfFloats( texture ) {
	const half = ( { data, width, height } ) => {
		const out = new Uint16Array( data.length );
		for ( let i = 0; i < data.length; i ++ ) out[ i ] = THREE.DataUtils.toHalfFloat( data[ i ] );
		return { data: out, width, height };
	};
	texture.mipmaps = texture.mipmaps.map( half );
	texture.image = texture.mipmaps[ 0 ];
	texture.type = THREE.HalfFloatType;
	texture.needsUpdate = true;
}

// What a device without OES_texture_float_linear gets (useSkinMaterial, at the first frame): a float32 texture
// with a linear filter is incomplete there (it reads as 0), so the mipmapped maps become half floats, still
// filtered, and the tables and other float maps nearest, read by the shader's explicit bilinear (four
// texelFetch, exact).
function fitFloatTextures( material ) {
	for ( const uniform of Object.values( material.uniforms ) ) {
		const texture = uniform.value;
		if ( ! texture || ! texture.isDataTexture || texture.type !== THREE.FloatType ) continue;
		if ( texture.userData.skinMipmapped ) toHalfFloats( texture );
		else { texture.minFilter = texture.magFilter = THREE.NearestFilter; texture.needsUpdate = true; }
	}
}

// A data image (16-bit PNG or float EXR) as an RGBA32F texture: PNGs decoded here (png16.js) to keep
// their 16 bits (three's default unsigned-byte textures keep 8, Chromium's <img> upload 11); no colour
// conversion, no premultiplication.  `table`: a LUT, whose row 0 is the file's bottom row (flipY), no mipmaps.
// `mipmapped`: a map that is read minified as often as magnified (the softened normals, the curvature): with
// its mip chain (float32), read trilinearly by the sampler as EEVEE reads them; without it a 1024^2 map on
// 80 px of screen aliases into speckle (the head's p99).  Every texture is made linearly filtered
// (OES_texture_float_linear); useSkinMaterial refits them for a device without it (fitFloatTextures).
export async function loadDataTexture( url, { table = false, mipmapped = false } = {} ) {
	let texture;
	if ( /\.exr$/i.test( url ) ) {
		const { EXRLoader } = await import( 'three/addons/loaders/EXRLoader.js' );
		const loader = new EXRLoader();
		loader.setDataType( THREE.FloatType );
		texture = await loader.loadAsync( url );
		// EXRLoader gives the rows bottom first (OpenGL's order): right for a table (row 0 = the file's
		// bottom row), upside down for a map, whose texel row 0 must be the file's top row as with the PNGs
		// (tests/test_web.py reads a thickness EXR at each texel's centre).
		if ( ! table ) flipRows( texture.image );
		texture.flipY = false;
	} else {
		const response = await fetch( url );
		if ( ! response.ok ) throw new Error( `cannot load ${url} (HTTP ${response.status})` );
		const { width, height, pixels } = await decodePng( await response.arrayBuffer() );
		let rows = pixels;
		if ( table ) { // row 0 of the table is the file's bottom row
			rows = new Float32Array( pixels.length );
			for ( let y = 0; y < height; y ++ ) rows.set( pixels.subarray( ( height - 1 - y ) * width * 4, ( height - y ) * width * 4 ), y * width * 4 );
		}
		// Data textures are not flipped: texel row 0 is the file's top row (a map, sampled with the glTF
		// coordinates as the loader's own textures) or the table's row 0.
		texture = new THREE.DataTexture( rows, width, height, THREE.RGBAFormat, THREE.FloatType );
		texture.flipY = false;
	}
	if ( mipmapped && ! table ) {
		const { data, width, height } = texture.image;
		let rgba = data;
		if ( data.length !== width * height * 4 ) { // EXRLoader's one- or two-channel formats
			const channels = data.length / ( width * height );
			rgba = new Float32Array( width * height * 4 );
			for ( let i = 0; i < width * height; i ++ ) {
				for ( let c = 0; c < 4; c ++ ) rgba[ i * 4 + c ] = c < channels ? data[ i * channels + c ] : ( c === 3 ? 1 : data[ i * channels ] );
			}
		}
		texture = mipmappedTexture( floatMipmaps( rgba, width, height ) );
	}
	texture.colorSpace = THREE.NoColorSpace;
	texture.premultiplyAlpha = false;
	texture.generateMipmaps = false;
	texture.wrapS = texture.wrapT = table ? THREE.ClampToEdgeWrapping : THREE.RepeatWrapping;
	// Maps are filtered (bilinear, like EEVEE's Linear image nodes when magnified; trilinear when mipmapped);
	// so are tables (one filtered fetch for the node group's explicit bilinear, skin_glsl.js skinLutFiltered).
	texture.minFilter = texture.magFilter = THREE.LinearFilter;
	if ( mipmapped && ! table ) texture.minFilter = THREE.LinearMipmapLinearFilter;
	texture.needsUpdate = true;
	return texture;
}

// The thickness (mm) of a texel from its encoding (schema 2): "mm" (the texel is mm, 100 = no hit) or
// "exp(-d/4mm)" (c = exp(-d / code_mm), 0 = no hit).  For GLSL: the decode as (mode, code_mm, no_hit_mm).
export function thicknessDecode( entry ) {
	const noHit = Number.isFinite( entry.no_hit_mm ) ? entry.no_hit_mm : 100.0;
	if ( entry.encoding === undefined || entry.encoding === 'mm' ) return new THREE.Vector3( 0, 0, noHit );
	const code = Number( entry.code_mm ) || Number( ( /exp\(-d\/([0-9.]+)mm\)/.exec( entry.encoding ) || [] )[ 1 ] );
	if ( ! Number.isFinite( code ) || code <= 0 ) throw new SkinSchemaError( `unknown thickness encoding ${entry.encoding}` );
	return new THREE.Vector3( 1, code, noHit );
}

// -- the shaders --------------------------------------------------------------------------------------

const VERTEX = /* glsl */ `
#include <common>
#include <shadowmap_pars_vertex>
attribute vec4 skinTangent;
attribute vec2 uv1;
varying vec3 vWorldPosition;
varying vec3 vWorldNormal;
varying vec4 vWorldTangent;
varying vec2 vUv0;
varying vec2 vUv1;
varying vec3 vViewPosition;
void main() {
	vUv0 = uv;
	vUv1 = uv1;
	vec4 worldPosition = modelMatrix * vec4( position, 1.0 );
	vWorldPosition = worldPosition.xyz;
	// World-space normal and tangent (the tangent is MikkTSpace's from the export: EEVEE's frame).
	mat3 normalWorld = mat3( transpose( inverse( modelMatrix ) ) );
	vWorldNormal = normalWorld * normal;
	vWorldTangent = vec4( mat3( modelMatrix ) * skinTangent.xyz, skinTangent.w );
	vec3 transformedNormal = normalMatrix * normal;
	vec4 mvPosition = viewMatrix * worldPosition;
	vViewPosition = - mvPosition.xyz;
	gl_Position = projectionMatrix * mvPosition;
	#include <shadowmap_vertex>
}
`;

const FRAGMENT = /* glsl */ `
#include <common>
#include <packing>
#include <lights_pars_begin>
#include <shadowmap_pars_fragment>
${SKIN_GLSL_FUNCTIONS}
varying vec3 vWorldPosition;
varying vec3 vWorldNormal;
varying vec4 vWorldTangent;
varying vec2 vUv0;
varying vec2 vUv1;
varying vec3 vViewPosition;

uniform int skinModel;            // 0 pre-integrated, 1 wrap lighting, 2 texture only (wrap with nothing wrapped)
uniform int debugBreak;           // tests only: 1 the LUT replaced by saturate(N.L), 2 red reads the detailed normal
uniform float scatterScale;
uniform float curvaturePerMm;     // the constant curvature (1/mm), without a curvature map
uniform vec3 softening;           // per channel, without baked softened normals
uniform float penumbraMm;
uniform float specularIntensity;
uniform float specularRoughness;
uniform float lobeSplit;
uniform vec3 ambientColor;
uniform float ambientAmount;
uniform float wrap;
uniform float scatterWidth;
uniform vec3 scatterColor;
uniform vec3 albedoColor;
uniform float specularMap;
uniform float shininessMap;
uniform float angularRadius[ SKIN_LIGHT_SLOTS ];  // per light of the loop order (directional, point, spot), radians
uniform sampler2D albedoMap;
uniform sampler2D normalMap;
uniform sampler2D curvatureMap;
uniform float curvatureMinRadiusMm;
uniform sampler2D softenedRed;
uniform sampler2D softenedGreen;
uniform sampler2D softenedBlue;
uniform sampler2D softenedRedGreen;    // packed (packSoftenedNormals): red xy, green xy
uniform sampler2D softenedBlueGreenZ;  // blue xyz, green z
uniform sampler2D lut;
uniform vec2 lutSize;
uniform float lutMinRadiusMm;
uniform sampler2D shadowLut;
uniform vec2 shadowLutSize;
uniform vec2 shadowLutAxes;
uniform sampler2D thicknessMap;
uniform vec3 thicknessDecode;     // (0: mm, 1: exp(-d / code); code mm; no-hit mm)
uniform vec3 meanDistanceMm;       // the profile's mean distance per channel (mm)
uniform vec4 transmissionModel;   // (code_mm, albedo min, albedo max, unused): extras.transmission
uniform vec3 transmissionTail[ SKIN_TAIL_TERMS ];

vec2 skinUv( int index ) { return index == 1 ? vUv1 : vUv0; }

// A tangent-space map (rgb = n * 0.5 + 0.5, OpenGL's +Y) in the mesh's tangent frame, as EEVEE's Normal Map
// node: B = w cross(N, T), the interpolated T not renormalised.
// m: the tangent-space vector (rgb * 2 - 1).
vec3 skinTangentToWorld( vec3 m, vec3 n, vec4 tangent ) {
	vec3 t = tangent.xyz;
	vec3 b = tangent.w * cross( n, t );
	return normalize( m.x * t + m.y * b + m.z * n );
}
vec3 skinTangentNormal( vec3 rgb, vec3 n, vec4 tangent ) { return skinTangentToWorld( rgb * 2.0 - 1.0, n, tangent ); }


void main() {
	vec3 smoothNormal = normalize( vWorldNormal ) * ( gl_FrontFacing ? 1.0 : -1.0 );
	vec4 tangent = vWorldTangent * ( gl_FrontFacing ? 1.0 : -1.0 );
	vec3 view = isOrthographic ? transformDirectionByInverseViewMatrix( vec3( 0.0, 0.0, 1.0 ), viewMatrix )
		: normalize( cameraPosition - vWorldPosition );
	vec3 albedo = albedoColor;
	#ifdef SKIN_ALBEDO_MAP
		albedo *= texture( albedoMap, skinUv( SKIN_ALBEDO_UV ) ).rgb;
	#endif
	vec3 detailed = smoothNormal;
	#ifdef SKIN_NORMAL_MAP
		detailed = skinTangentNormal( texture( normalMap, skinUv( SKIN_NORMAL_UV ) ).rgb, smoothNormal, tangent );
	#endif
	bool wrapModel = skinModel != 0;
	// The per-channel normals and the Lambert normal EEVEE lights (node_groups/skin_material.py).
	vec3 channelNormal[ 3 ];
	vec3 lambertNormal = smoothNormal;
	#if defined( SKIN_SOFTENED_NORMALS )
		vec2 softUv = skinUv( SKIN_SOFTENED_UV );
		// Mipmapped half floats, filtered by the sampler (loadDataTexture's mipmapped option).
		#ifdef SKIN_SOFTENED_PACKED
			// Two fetches for the three maps (packSoftenedNormals); red's z rebuilt from its x and y.
			vec3 red, green, blue;
			skinSoftenedNormals( texture( softenedRedGreen, softUv ), texture( softenedBlueGreenZ, softUv ), red, green, blue );
			channelNormal[ 0 ] = skinTangentToWorld( red, smoothNormal, tangent );
			channelNormal[ 1 ] = skinTangentToWorld( green, smoothNormal, tangent );
			channelNormal[ 2 ] = skinTangentToWorld( blue, smoothNormal, tangent );
		#else
			channelNormal[ 0 ] = skinTangentNormal( texture( softenedRed, softUv ).rgb, smoothNormal, tangent );
			channelNormal[ 1 ] = skinTangentNormal( texture( softenedGreen, softUv ).rgb, smoothNormal, tangent );
			channelNormal[ 2 ] = skinTangentNormal( texture( softenedBlue, softUv ).rgb, smoothNormal, tangent );
		#endif
		lambertNormal = channelNormal[ 1 ];
	#elif defined( SKIN_NORMAL_MAP )
		for ( int c = 0; c < 3; c ++ ) channelNormal[ c ] = normalize( mix( detailed, smoothNormal, softening[ c ] ) );
		lambertNormal = channelNormal[ 1 ];
	#else
		channelNormal[ 0 ] = channelNormal[ 1 ] = channelNormal[ 2 ] = detailed;
	#endif
	if ( debugBreak == 2 ) channelNormal[ 0 ] = detailed;
	if ( wrapModel ) lambertNormal = smoothNormal;
	float scale = max( scatterScale, 1e-3 );
	float curvature = curvaturePerMm;
	#ifdef SKIN_CURVATURE_MAP
		curvature = texture( curvatureMap, skinUv( SKIN_CURVATURE_UV ) ).r / curvatureMinRadiusMm;
	#endif
	vec2 lutRow = skinLutRow( curvature * scale, lutMinRadiusMm, lutSize.y );
	float intensity = specularIntensity * specularMap;

	// Every light three renders: direction (world), radiance (a white Lambertian surface facing it would
	// reflect this), visibility from three's shadow maps, whether it casts a shadow.
	vec3 lightDir[ SKIN_LIGHT_SLOTS ];
	vec3 radiance[ SKIN_LIGHT_SLOTS ];
	float visibility[ SKIN_LIGHT_SLOTS ];
	bool shadowed[ SKIN_LIGHT_SLOTS ];
	// Slots by light type (directional, point, spot), each a constant once three has unrolled its loops:
	// arrays indexed by constants stay in registers (SwiftShader spills arrays indexed at run time).
	vec3 viewPosition = - vViewPosition;
	#if NUM_DIR_LIGHTS > 0
		DirectionalLight directionalLight;
		#if defined( USE_SHADOWMAP ) && NUM_DIR_LIGHT_SHADOWS > 0
		DirectionalLightShadow directionalLightShadow;
		#endif
		#pragma unroll_loop_start
		for ( int i = 0; i < NUM_DIR_LIGHTS; i ++ ) { {
			directionalLight = directionalLights[ i ];
			lightDir[ i ] = transformDirectionByInverseViewMatrix( directionalLight.direction, viewMatrix );
			radiance[ i ] = directionalLight.color * RECIPROCAL_PI;
			visibility[ i ] = 1.0;
			shadowed[ i ] = false;
			#if defined( USE_SHADOWMAP ) && ( UNROLLED_LOOP_INDEX < NUM_DIR_LIGHT_SHADOWS )
			directionalLightShadow = directionalLightShadows[ i ];
			visibility[ i ] = getShadow( directionalShadowMap[ i ], directionalLightShadow.shadowMapSize, directionalLightShadow.shadowIntensity, directionalLightShadow.shadowBias, directionalLightShadow.shadowRadius, vDirectionalShadowCoord[ i ] );
			shadowed[ i ] = true;
			#endif
		} }
		#pragma unroll_loop_end
	#endif
	#if NUM_POINT_LIGHTS > 0
		PointLight pointLight;
		#if defined( USE_SHADOWMAP ) && NUM_POINT_LIGHT_SHADOWS > 0
		PointLightShadow pointLightShadow;
		#endif
		#pragma unroll_loop_start
		for ( int i = 0; i < NUM_POINT_LIGHTS; i ++ ) { {
			pointLight = pointLights[ i ];
			vec3 toLight = pointLight.position - viewPosition;
			float d2 = max( dot( toLight, toLight ), 1e-8 );
			lightDir[ NUM_DIR_LIGHTS + UNROLLED_LOOP_INDEX ] = transformDirectionByInverseViewMatrix( toLight, viewMatrix );
			radiance[ NUM_DIR_LIGHTS + UNROLLED_LOOP_INDEX ] = pointLight.color * RECIPROCAL_PI / d2;
			visibility[ NUM_DIR_LIGHTS + UNROLLED_LOOP_INDEX ] = 1.0;
			shadowed[ NUM_DIR_LIGHTS + UNROLLED_LOOP_INDEX ] = false;
			#if defined( USE_SHADOWMAP ) && ( UNROLLED_LOOP_INDEX < NUM_POINT_LIGHT_SHADOWS )
			pointLightShadow = pointLightShadows[ i ];
			visibility[ NUM_DIR_LIGHTS + UNROLLED_LOOP_INDEX ] = getPointShadow( pointShadowMap[ i ], pointLightShadow.shadowMapSize, pointLightShadow.shadowIntensity, pointLightShadow.shadowBias, pointLightShadow.shadowRadius, vPointShadowCoord[ i ], pointLightShadow.shadowCameraNear, pointLightShadow.shadowCameraFar );
			shadowed[ NUM_DIR_LIGHTS + UNROLLED_LOOP_INDEX ] = true;
			#endif
		} }
		#pragma unroll_loop_end
	#endif
	#if NUM_SPOT_LIGHTS > 0
		SpotLight spotLight;
		#if defined( USE_SHADOWMAP ) && NUM_SPOT_LIGHT_SHADOWS > 0
		SpotLightShadow spotLightShadow;
		#endif
		#pragma unroll_loop_start
		for ( int i = 0; i < NUM_SPOT_LIGHTS; i ++ ) { {
			spotLight = spotLights[ i ];
			vec3 toLight = spotLight.position - viewPosition;
			float d2 = max( dot( toLight, toLight ), 1e-8 );
			vec3 l = normalize( toLight );
			// Blender's blend: smoothstep over (cos(size/2), cos(size/2) + (1 - cos(size/2)) blend) (blenderSpot).
			float cone = smoothstep( spotLight.coneCos, spotLight.penumbraCos, dot( l, spotLight.direction ) );
			lightDir[ NUM_DIR_LIGHTS + NUM_POINT_LIGHTS + UNROLLED_LOOP_INDEX ] = transformDirectionByInverseViewMatrix( toLight, viewMatrix );
			radiance[ NUM_DIR_LIGHTS + NUM_POINT_LIGHTS + UNROLLED_LOOP_INDEX ] = spotLight.color * RECIPROCAL_PI * cone / d2;
			visibility[ NUM_DIR_LIGHTS + NUM_POINT_LIGHTS + UNROLLED_LOOP_INDEX ] = 1.0;
			shadowed[ NUM_DIR_LIGHTS + NUM_POINT_LIGHTS + UNROLLED_LOOP_INDEX ] = false;
			#if defined( USE_SHADOWMAP ) && ( UNROLLED_LOOP_INDEX < NUM_SPOT_LIGHT_SHADOWS )
			spotLightShadow = spotLightShadows[ i ];
			visibility[ NUM_DIR_LIGHTS + NUM_POINT_LIGHTS + UNROLLED_LOOP_INDEX ] = getShadow( spotShadowMap[ i ], spotLightShadow.shadowMapSize, spotLightShadow.shadowIntensity, spotLightShadow.shadowBias, spotLightShadow.shadowRadius, vSpotLightCoord[ i ] );
			shadowed[ NUM_DIR_LIGHTS + NUM_POINT_LIGHTS + UNROLLED_LOOP_INDEX ] = true;
			#endif
		} }
		#pragma unroll_loop_end
	#endif

	// World light: a uniform world (three's ambient and hemisphere lights, light probes) through the Lambert
	// normal; per unit albedo it is irradiance / pi.
	vec3 worldIrradiance = getAmbientLightIrradiance( ambientLightColor );
	vec3 lambertView = transformDirection( lambertNormal, viewMatrix );
	#if defined( USE_LIGHT_PROBES )
		worldIrradiance += getLightProbeIrradiance( lightProbe, lambertView );
	#endif
	#if ( NUM_HEMI_LIGHTS > 0 )
		#pragma unroll_loop_start
		for ( int i = 0; i < NUM_HEMI_LIGHTS; i ++ ) { {
			worldIrradiance += getHemisphereLightIrradiance( hemisphereLights[ i ], lambertView );
		} }
		#pragma unroll_loop_end
	#endif
	vec3 world = worldIrradiance * RECIPROCAL_PI;

	// What EEVEE's Diffuse BSDF (Shader to RGB) gives the material: S = world + sum V R saturate(N_s.L), and
	// the one visibility the material reads off it (node_groups/skin_material.py _visibility).
	vec3 lambertLight = world;
	float measured = 0.0, expected = 0.0;
	bool anyShadowed = false;
	#pragma unroll_loop_start
	for ( int i = 0; i < SKIN_LIGHT_COUNT; i ++ ) { {
		lightDir[ i ] = normalize( lightDir[ i ] );
		float lambert = max( dot( lambertNormal, lightDir[ i ] ), 0.0 );
		lambertLight += visibility[ i ] * radiance[ i ] * lambert;
		float term = average( radiance[ i ] ) * lambert;
		if ( shadowed[ i ] ) { expected += term; anyShadowed = true; } else { measured -= term; }
	} }
	#pragma unroll_loop_end
	measured += average( lambertLight );
	float estimate = anyShadowed ? ( expected != 0.0 ? clamp( measured / expected, 0.0, 1.0 ) : 0.0 ) : 1.0;

	vec3 diffuseLight = lambertLight;
	vec3 specular = vec3( 0.0 );
	bool physical = ! wrapModel && SKIN_PHYSICAL == 1;
	#pragma unroll_loop_start
	for ( int i = 0; i < SKIN_LIGHT_COUNT; i ++ ) { {
		vec3 l = lightDir[ i ];
		vec3 d;
		float spec;
		vec3 specColor;
		if ( wrapModel ) {
			float w = skinModel == 2 ? 0.0 : wrap;
			float sw = skinModel == 2 ? 0.0 : scatterWidth;
			d = skinWrapDiffuse( dot( detailed, l ), w, sw, scatterColor );
			float wrapped = ( dot( detailed, l ) + w ) / ( w + 1.0 );
			spec = wrapped > 0.0 ? pow( max( dot( detailed, normalize( view + l ) ), 0.0 ), 40.0 ) : 0.0;
			specColor = PAPER_SPECULAR * intensity;
		} else {
			// One LUT lookup a channel, each at its own normal's N.L (written out: no array indexed in a loop).
			vec3 ndotl = vec3( dot( channelNormal[ 0 ], l ), dot( channelNormal[ 1 ], l ), dot( channelNormal[ 2 ], l ) );
			d = debugBreak == 1 ? clamp( ndotl, 0.0, 1.0 ) : vec3( skinLut( lut, lutSize, ndotl.r, lutRow ).r,
				skinLut( lut, lutSize, ndotl.g, lutRow ).g, skinLut( lut, lutSize, ndotl.b, lutRow ).b );
			if ( physical ) {
				spec = skinPhysicalSpecular( detailed, view, l, specularRoughness, lobeSplit, intensity, angularRadius[ i ] );
				specColor = vec3( 1.0 );
			} else {
				spec = skinPaperSpecular( detailed, view, l, shininessMap );
				specColor = PAPER_SPECULAR * intensity;
			}
		}
		float lambert = max( dot( lambertNormal, l ), 0.0 );
		if ( shadowed[ i ] ) {
			// Penner's composition: the skin diffuse times the (scattered, per channel) shadow, ignored near
			// and past the terminator, where a convex surface shadows itself (node_groups/skin_light_mix.py).
			float facing = skinSmoothstep( 0.0, ${ TERMINATOR_WIDTH.toFixed( 4 ) }, dot( smoothNormal, l ) );
			vec3 scattered = vec3( estimate );
			#ifdef SKIN_SHADOW_LUT
				scattered = skinShadowLut( shadowLut, shadowLutSize, shadowLutAxes, estimate, penumbraMm / scale );
			#endif
			diffuseLight += radiance[ i ] * ( max( scattered, vec3( 1.0 - facing ) ) * d - estimate * lambert );
			specular += radiance[ i ] * estimate * spec * specColor;
		} else {
			diffuseLight += radiance[ i ] * ( d - lambert );
			specular += radiance[ i ] * spec * specColor;
		}
		#ifdef SKIN_THICKNESS_MAP
		if ( ! wrapModel ) {
			// Light through thin parts: no shadow (node_groups/skin_transmission.py).
			float code = skinThicknessCode( skinMap( thicknessMap, skinUv( SKIN_THICKNESS_UV ) ).r, thicknessDecode, transmissionModel.x );
			vec3 t = skinTransmittance( code, albedo, scale, meanDistanceMm, transmissionModel, transmissionTail );
			diffuseLight += t * skinBackIrradiance( dot( smoothNormal, l ), ${ TRANSMISSION_WRAP.toFixed( 4 ) } ) * radiance[ i ];
		}
		#endif
	} }
	#pragma unroll_loop_end
	diffuseLight = mix( diffuseLight, ambientColor, ambientAmount );
	vec3 diffuse = diffuseLight * albedo;
	if ( physical ) {
		// The lobes reflect F(N.V) of the light, which the diffuse then lacks.
		diffuse *= 1.0 - clamp( skinSchlick( dot( detailed, view ) ) * intensity, 0.0, 1.0 );
		specular += world * skinWorldSpecular( dot( detailed, view ), specularRoughness, lobeSplit, intensity );
	}
	gl_FragColor = vec4( max( diffuse + specular, 0.0 ), 1.0 );
	#ifdef SKIN_OUTPUT_TRANSFORM
		#include <tonemapping_fragment>
		#include <colorspace_fragment>
	#endif
}
`;

function defineTexture( defines, uniforms, name, define, texture, uvIndex ) {
	if ( ! texture ) return;
	uniforms[ name ].value = texture;
	defines[ define ] = '';
	defines[ `${define.replace( /_MAP$|_NORMALS$/, '' )}_UV` ] = String( uvIndex | 0 );
}

// extras.transmission's quartics as SKIN_TAIL_TERMS rows of (m / l, C1, C2), highest power first; null
// when the extras lack them (an export before the model: transmission off, with a note).
export function transmissionTailOf( model ) {
	const p = model && model.polynomials;
	if ( ! p || ! [ 'inverse_length', 'c1', 'c2' ].every( ( k ) => Array.isArray( p[ k ] ) && p[ k ].length === 5 ) ) return null;
	return [ 0, 1, 2, 3, 4 ].map( ( i ) => new THREE.Vector3( p.inverse_length[ i ], p.c1[ i ], p.c2[ i ] ) );
}

// The transmittance model's uniforms from extras.transmission and the profile's mean distance (mm).
export function setTransmission( uniforms, model, meanDistanceMm ) {
	transmissionTailOf( model ).forEach( ( row, i ) => uniforms.transmissionTail.value[ i ].copy( row ) );
	const [ lo, hi ] = model.albedo_range || [ 0.5, 0.9 ];
	uniforms.transmissionModel.value.set( model.code_mm ?? 4, lo, hi, 0 );
	uniforms.meanDistanceMm.value.set( ...meanDistanceMm );
}

// The uniforms of the material with every control at its default.
function makeUniforms() {
	return THREE.UniformsUtils.merge( [ THREE.UniformsLib.lights, {
		skinModel: { value: 0 }, debugBreak: { value: 0 }, scatterScale: { value: 1.0 }, curvaturePerMm: { value: 0.1 },
		softening: { value: new THREE.Vector3( 1.0, 0.22, 0.14 ) }, penumbraMm: { value: 20.0 },
		specularIntensity: { value: 1.0 }, specularRoughness: { value: 0.45 }, lobeSplit: { value: 0.0 },
		ambientColor: { value: new THREE.Vector3( 0.05, 0.05, 0.05 ) }, ambientAmount: { value: 0.0 },
		wrap: { value: 0.5 }, scatterWidth: { value: 0.3 }, scatterColor: { value: new THREE.Vector3( 0.15, 0, 0 ) },
		albedoColor: { value: new THREE.Vector3( 0.80, 0.56, 0.47 ) }, specularMap: { value: 1.0 },
		shininessMap: { value: 1.0 / 128.0 }, angularRadius: { value: new Array( 8 ).fill( 0.5 * DEFAULT_SUN_ANGLE ) },
		albedoMap: { value: null }, normalMap: { value: null }, curvatureMap: { value: null },
		curvatureMinRadiusMm: { value: 1.0 }, softenedRed: { value: null }, softenedGreen: { value: null },
		softenedBlue: { value: null }, softenedRedGreen: { value: null }, softenedBlueGreenZ: { value: null }, lut: { value: null }, lutSize: { value: new THREE.Vector2( 2, 2 ) },
		lutMinRadiusMm: { value: 1.0 }, shadowLut: { value: null }, shadowLutSize: { value: new THREE.Vector2( 2, 2 ) },
		shadowLutAxes: { value: new THREE.Vector2( 1, 100 ) }, thicknessMap: { value: null },
		thicknessDecode: { value: new THREE.Vector3( 0, 0, 100 ) },
		meanDistanceMm: { value: new THREE.Vector3( 1, 1, 1 ) }, transmissionModel: { value: new THREE.Vector4( 4, 0.5, 0.9, 0 ) },
		transmissionTail: { value: new Array( 5 ).fill( 0 ).map( () => new THREE.Vector3() ) },
	} ] );
}

export class SkinMaterial extends THREE.ShaderMaterial {

	constructor( { physical = true, outputTransform = false } = {} ) {
		super( {
			uniforms: makeUniforms(), vertexShader: VERTEX, fragmentShader: FRAGMENT, lights: true,
			defines: { SKIN_PHYSICAL: physical ? 1 : 0, ...( outputTransform ? { SKIN_OUTPUT_TRANSFORM: '' } : {} ) },
		} );
		this.isSkinMaterial = true;
		// The number of lights as a literal before three unrolls its loops (its own light loops are unrolled by
		// type; the skin's loops over every light too): the per-light arrays are then indexed by constants.
		// three's program cache key already holds the light counts.
		this.onBeforeCompile = ( shader ) => {
			const lights = shader.numDirLights + shader.numPointLights + shader.numSpotLights;
			shader.fragmentShader = shader.fragmentShader.replace( /SKIN_LIGHT_COUNT/g, String( lights ) )
				.replace( /SKIN_LIGHT_SLOTS/g, String( Math.max( lights, 1 ) ) );
		};
		// Whether the device filters float32 textures (OES_texture_float_linear); null until useSkinMaterial's
		// first frame sets it and fits the textures to it.
		this.floatLinear = null;
		this.type = 'SkinMaterial';
		// What the page should say: missing sidecars, fallbacks (item 7 of issue 26).
		this.notes = [];
		this.lodPixels = DEFAULT_LOD_PIXELS;
		// The look asked for: 'PRE_INTEGRATED', 'WRAP', 'TEXTURE_ONLY', or 'AUTO' (level of detail by size).
		this.look = 'AUTO';
		this.exportedModel = 'PRE_INTEGRATED';
		this.hasLut = false;
	}

	// Set a live control by the Blender material's input name (the extras' "controls" use the same names).
	setControl( name, value ) {
		const path = UNIFORM_OF[ name ];
		if ( ! path ) return false;
		const [ key, component ] = path.split( '.' );
		const uniform = this.uniforms[ key ];
		if ( component ) uniform.value[ component ] = Number( value );
		else if ( uniform.value && uniform.value.isVector3 ) uniform.value.set( value[ 0 ], value[ 1 ], value[ 2 ] );
		else uniform.value = Number( value );
		return true;
	}

	getControl( name ) {
		const [ key, component ] = UNIFORM_OF[ name ].split( '.' );
		const value = this.uniforms[ key ].value;
		return component ? value[ component ] : ( value.isVector3 ? value.toArray() : value );
	}

	// Which model to shade with for an object `pixels` across on screen (the plan's level of detail).
	modelFor( pixels ) {
		let look = this.look;
		if ( look === 'AUTO' ) look = this.exportedModel === 'WRAP' || pixels < this.lodPixels ? 'WRAP' : 'PRE_INTEGRATED';
		if ( look === 'PRE_INTEGRATED' && ! this.hasLut ) look = 'WRAP';
		return MODELS[ look ];
	}

	// The per-frame level of detail and the lights' angular radii (onBeforeRender of the mesh).
	updateFor( renderer, scene, camera, object ) {
		if ( ! object.geometry.boundingSphere ) object.geometry.computeBoundingSphere();
		const sphere = object.geometry.boundingSphere.clone().applyMatrix4( object.matrixWorld );
		const size = renderer.getDrawingBufferSize( new THREE.Vector2() );
		let pixels;
		if ( camera.isOrthographicCamera ) {
			pixels = 2 * sphere.radius * camera.zoom / ( camera.top - camera.bottom ) * size.y;
		} else {
			const distance = Math.max( sphere.center.distanceTo( camera.getWorldPosition( new THREE.Vector3() ) ), 1e-6 );
			pixels = 2 * sphere.radius / distance / Math.tan( THREE.MathUtils.degToRad( camera.fov ) / 2 ) * size.y / 2;
		}
		this.uniforms.skinModel.value = this.modelFor( pixels );
		// The same order as the shader's loop: directional (shadow casters first, as three sorts them), point, spot.
		const lights = [];
		scene.traverseVisible( ( o ) => { if ( o.isLight ) lights.push( o ); } );
		const order = ( type ) => lights.filter( ( l ) => l[ type ] ).sort( ( a, b ) => ( b.castShadow ? 1 : 0 ) - ( a.castShadow ? 1 : 0 ) );
		const ordered = [ ...order( 'isDirectionalLight' ), ...order( 'isPointLight' ), ...order( 'isSpotLight' ) ];
		const radii = this.uniforms.angularRadius.value;
		while ( radii.length < ordered.length ) radii.push( 0.5 * DEFAULT_SUN_ANGLE );
		ordered.forEach( ( light, i ) => {
			if ( light.isDirectionalLight ) radii[ i ] = light.userData.angularRadius ?? 0.5 * DEFAULT_SUN_ANGLE;
			else {
				const distance = Math.max( light.getWorldPosition( new THREE.Vector3() ).distanceTo( sphere.center ), 1e-6 );
				radii[ i ] = ( light.userData.radius ?? 0.1 ) / distance;
			}
		} );
		return pixels;
	}

	// Builds the skin material of glTF material `materialIndex` from its extras.skin_shading and sidecars.
	// `gltf`: GLTFLoader's result.  Returns the SkinMaterial, or, when the material has no skin extras, the
	// loader's own MeshStandardMaterial with `userData.skinNote` saying so.  A schema newer than
	// SCHEMA_VERSIONS throws SkinSchemaError.  Options: `baseUrl` (where the sidecars are; default the
	// glTF's folder), `loadTexture` (url, {table}) => Promise<Texture> (default loadDataTexture).
	static async fromGltf( gltf, materialIndex, options = {} ) {
		const parser = gltf.parser;
		const definition = parser.json.materials[ materialIndex ];
		const standard = await parser.getDependency( 'material', materialIndex );
		const extras = definition.extras && definition.extras.skin_shading;
		if ( ! extras ) {
			standard.userData.skinNote = `material '${definition.name || materialIndex}' has no extras.skin_shading: ` +
				'shown as the plain PBR material';
			return standard;
		}
		const version = Number( extras.version );
		if ( ! SCHEMA_VERSIONS.includes( version ) ) {
			throw new SkinSchemaError( `material '${definition.name || materialIndex}': extras.skin_shading version ` +
				`${extras.version} is not one this viewer reads (${SCHEMA_VERSIONS.join( ', ' )})` +
				( version > Math.max( ...SCHEMA_VERSIONS ) ? ': update the viewer' : '' ) );
		}
		const baseUrl = options.baseUrl ?? parser.options.path ?? '';
		const load = options.loadTexture ?? loadDataTexture;
		const material = new SkinMaterial( { physical: extras.specular_model !== 'PAPER', outputTransform: !! options.outputTransform } );
		material.name = definition.name || 'skin';
		material.userData.loaderMaterial = standard; // the loader's own PBR material (the cost benchmark's baseline)
		material.exportedModel = extras.model === 'WRAP' ? 'WRAP' : 'PRE_INTEGRATED';
		const uniforms = material.uniforms;
		const defines = material.defines;
		for ( const [ name, value ] of Object.entries( extras.controls || {} ) ) material.setControl( name, value );
		if ( extras.scatter_scale !== undefined ) material.setControl( 'Scatter Scale', extras.scatter_scale );

		// The PBR part the loader read: albedo (factor and texture) and the user's normal map.
		const pbr = definition.pbrMetallicRoughness || {};
		// The albedo is the PBR part's (texture x factor, the factor 1 when absent), never the extras' Albedo
		// control: that is the group's unlinked default, which a texture linked in Blender overrides.
		uniforms.albedoColor.value.set( ...( pbr.baseColorFactor || [ 1, 1, 1 ] ).slice( 0, 3 ) );
		if ( standard.map ) defineTexture( defines, uniforms, 'albedoMap', 'SKIN_ALBEDO_MAP', standard.map, pbr.baseColorTexture?.texCoord );
		if ( standard.normalMap ) defineTexture( defines, uniforms, 'normalMap', 'SKIN_NORMAL_MAP', standard.normalMap, definition.normalTexture?.texCoord );

		const fetch = async ( section, uri, table, mipmapped = false ) => {
			try {
				return await load( new URL( uri, new URL( baseUrl, location.href ) ).href, { table, mipmapped } );
			} catch ( error ) {
				material.notes.push( `missing sidecar ${uri} (${section}): ${error.message}` );
				return null;
			}
		};
		const jobs = [];
		const curvature = extras.curvature || {};
		if ( curvature.constant_per_mm !== undefined ) uniforms.curvaturePerMm.value = curvature.constant_per_mm;
		if ( curvature.uri && ( curvature.material_uses ?? 'texture' ) === 'texture' ) {
			jobs.push( fetch( 'curvature', curvature.uri, false, true ).then( ( texture ) => {
				if ( ! texture ) { material.notes.push( `curvature: the constant ${uniforms.curvaturePerMm.value} /mm instead` ); return; }
				uniforms.curvatureMinRadiusMm.value = curvature.min_radius_mm ?? 1.0;
				defineTexture( defines, uniforms, 'curvatureMap', 'SKIN_CURVATURE_MAP', texture, curvature.texCoord );
			} ) );
		}
		const softened = extras.softened_normals;
		if ( softened && softened.red && softened.green && softened.blue ) {
			material.userData.softenedUrls = [ 'red', 'green', 'blue' ].map( ( c ) => new URL( softened[ c ], new URL( baseUrl, location.href ) ).href );
			jobs.push( Promise.all( [ 'red', 'green', 'blue' ].map( ( c ) => fetch( 'softened_normals', softened[ c ], false, true ) ) )
				.then( ( [ r, g, b ] ) => {
					if ( ! ( r && g && b ) ) { material.notes.push( 'softened normals: blended from the normal map by the Softening controls instead' ); return; }
					const packed = packSoftenedNormals( r, g, b );
					if ( packed ) {
						[ uniforms.softenedRedGreen.value, uniforms.softenedBlueGreenZ.value ] = packed;
						defines.SKIN_SOFTENED_PACKED = '';
					} else {
						uniforms.softenedRed.value = r; uniforms.softenedGreen.value = g; uniforms.softenedBlue.value = b;
					}
					defines.SKIN_SOFTENED_NORMALS = '';
					defines.SKIN_SOFTENED_UV = String( softened.texCoord | 0 );
				} ) );
		}
		if ( extras.lut && extras.lut.uri ) {
			jobs.push( fetch( 'lut', extras.lut.uri, true ).then( ( texture ) => {
				if ( ! texture ) { material.notes.push( 'LUT: wrap lighting (Algorithm 1) instead of the pre-integrated look' ); return; }
				const axes = extras.lut.axes || {};
				uniforms.lut.value = texture;
				uniforms.lutSize.value.set( axes.width ?? texture.image.width, axes.height ?? texture.image.height );
				uniforms.lutMinRadiusMm.value = axes.min_radius_mm ?? 1.0;
				material.hasLut = true;
			} ) );
		} else {
			material.notes.push( 'no LUT in the export: wrap lighting (Algorithm 1) only' );
		}
		if ( extras.shadow_lut && extras.shadow_lut.uri ) {
			jobs.push( fetch( 'shadow_lut', extras.shadow_lut.uri, true ).then( ( texture ) => {
				if ( ! texture ) { material.notes.push( 'penumbra LUT: shadow edges without scattering instead' ); return; }
				const axes = extras.shadow_lut.axes || {};
				uniforms.shadowLut.value = texture;
				uniforms.shadowLutSize.value.set( axes.width ?? 64, axes.height ?? 32 );
				uniforms.shadowLutAxes.value.set( axes.min_width_mm ?? 1.0, axes.max_width_mm ?? 100.0 );
				defines.SKIN_SHADOW_LUT = '';
			} ) );
		}
		const thickness = version >= 2 ? extras.thickness : null;
		const profile = extras.profile;
		if ( thickness && thickness.uri ) {
			if ( thickness.material_uses === 'none' ) {
				// The EEVEE material does not simulate transmission (its plan turned it off): neither does this.
			} else if ( ! profile || ! profile.mean_distance_mm || ! transmissionTailOf( extras.transmission ) ) {
				material.notes.push( 'thickness: no profile or transmission model in the extras, transmission off' );
			} else {
				jobs.push( fetch( 'thickness', thickness.uri, false ).then( ( texture ) => {
					if ( ! texture ) { material.notes.push( 'thickness: transmission off' ); return; }
					uniforms.thicknessDecode.value.copy( thicknessDecode( thickness ) );
					setTransmission( uniforms, extras.transmission, profile.mean_distance_mm );
					defineTexture( defines, uniforms, 'thicknessMap', 'SKIN_THICKNESS_MAP', texture, thickness.texCoord );
				} ) );
			}
		}
		await Promise.all( jobs );
		material.needsUpdate = true;
		return material;
	}
}

// Gives `mesh` the skin material: MikkTSpace tangents from the export as `skinTangent` (the shader never
// makes its own; a mesh without them gets a note and a flat frame), and the per-frame level of detail.
export function useSkinMaterial( mesh, material ) {
	const geometry = mesh.geometry;
	const tangent = geometry.getAttribute( 'tangent' );
	if ( tangent ) {
		geometry.setAttribute( 'skinTangent', tangent );
	} else {
		material.notes.push( `mesh '${mesh.name}' has no TANGENT attribute: normal maps are ignored (export with tangents)` );
		delete material.defines.SKIN_NORMAL_MAP;
		delete material.defines.SKIN_SOFTENED_NORMALS;
		geometry.setAttribute( 'skinTangent', new THREE.BufferAttribute( new Float32Array( geometry.getAttribute( 'position' ).count * 4 ), 4 ) );
		material.needsUpdate = true;
	}
	if ( ! geometry.getAttribute( 'uv1' ) && geometry.getAttribute( 'uv' ) ) geometry.setAttribute( 'uv1', geometry.getAttribute( 'uv' ) );
	mesh.material = material;
	let checked = false;
	mesh.onBeforeRender = ( renderer, scene, camera ) => {
		if ( ! checked ) {
			checked = true;
			if ( material.floatLinear === null ) { // once a material, however many meshes share it
				material.floatLinear = renderer.extensions.has( 'OES_texture_float_linear' );
				if ( material.floatLinear ) material.defines.SKIN_FLOAT_LINEAR = '';
				else fitFloatTextures( material );
				material.needsUpdate = true;
			}
		}
		material.updateFor( renderer, scene, camera, mesh );
	};
}
