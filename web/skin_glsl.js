// The skin's shading in GLSL ES 3.00: the same lines as node_groups/*.py and their numpy twins in
// skin_shading/core (shading.py, lut.py, transmission.py).  Kept in its own module so that a test page can
// evaluate these functions alone at given inputs (tests/test_web.py compares them with numpy).
//
// Units: lengths in mm where a name says so; radiances are what a white Lambertian surface facing the light
// reflects (a Blender sun of strength S gives S / pi); angles in radians.

export const SKIN_GLSL_FUNCTIONS = /* glsl */ `
// Skin's reflectance at normal incidence (IOR 1.4).
const float SKIN_F0 = 0.027777777777777776;
const vec3 PAPER_SPECULAR = vec3( 0.094, 0.114, 0.173 );

// Hermite smoothstep; equal edges give 0 (Blender's Map Range), reversed edges mirror it.
float skinSmoothstep( float edge0, float edge1, float x ) {
	float span = edge1 - edge0;
	if ( span == 0.0 ) return 0.0;
	float t = clamp( ( x - edge0 ) / span, 0.0, 1.0 );
	return t * t * ( 3.0 - 2.0 * t );
}

// (first texel, blend weight) of an explicit bilinear lookup at grid coordinate coord in [0, 1] over size
// texel centres, the last pair serving coord = 1 (Graph.texel).
vec2 skinTexel( float coord, float size ) {
	float position = coord * ( size - 1.0 );
	float first = floor( min( position, size - 2.0 ) );
	return vec2( first, position - first );
}

// A table's explicit bilinear filter: four texel fetches at (column, row), each (first texel, weight).
vec3 skinBilinearTaps( sampler2D table, vec2 column, vec2 row ) {
	ivec2 c0 = ivec2( int( column.x ), int( row.x ) );
	vec3 t00 = texelFetch( table, c0, 0 ).rgb;
	vec3 t10 = texelFetch( table, c0 + ivec2( 1, 0 ), 0 ).rgb;
	vec3 t01 = texelFetch( table, c0 + ivec2( 0, 1 ), 0 ).rgb;
	vec3 t11 = texelFetch( table, c0 + ivec2( 1, 1 ), 0 ).rgb;
	return mix( mix( t00, t10, column.y ), mix( t01, t11, column.y ), row.y );
}

// The pre-integrated LUT (RGB D(N.L, curvature)) read at one channel's N.L, as the node group reads it: four
// texel fetches and an explicit bilinear filter (no sampler filtering, so no filtering precision and no
// mipmaps).  The table's row 0 (s = 0, flat) is texel row 0.  lutSize: (width, height) in texels.
// row: (row0, row weight) from skinLutRow.
vec3 skinLutTaps( sampler2D lut, vec2 lutSize, float ndotl, vec2 row ) {
	return skinBilinearTaps( lut, skinTexel( clamp( ndotl, -1.0, 1.0 ) * 0.5 + 0.5, lutSize.x ), row );
}

// The same lookup read by the sampler's bilinear filter: one fetch where the four taps take four.  The LUT's
// texel centres sit at (i + 0.5) / size, so grid position p = coord (size - 1) is texture coordinate
// (p + 0.5) / size.  Exact but for the sampler's sub-texel weights (SKIN_FLOAT_LINEAR: a float32 table
// filtered by the device, OES_texture_float_linear; without it a linear filter on it would give nothing).
vec3 skinLutFiltered( sampler2D lut, vec2 lutSize, float ndotl, vec2 row ) {
	float column = ( clamp( ndotl, -1.0, 1.0 ) * 0.5 + 0.5 ) * ( lutSize.x - 1.0 );
	return textureLod( lut, ( vec2( column, row.x + row.y ) + 0.5 ) / lutSize, 0.0 ).rgb;
}

// The lookup the material uses: filtered by the sampler where the device filters float32, else the taps.
vec3 skinLut( sampler2D lut, vec2 lutSize, float ndotl, vec2 row ) {
	#ifdef SKIN_FLOAT_LINEAR
		return skinLutFiltered( lut, lutSize, ndotl, row );
	#else
		return skinLutTaps( lut, lutSize, ndotl, row );
	#endif
}

// The LUT's row (first row, weight) for a curvature (1/mm, Scatter Scale included): s = clamp(k r_min, 0, 1).
vec2 skinLutRow( float curvaturePerMm, float minRadiusMm, float lutHeight ) {
	return skinTexel( clamp( curvaturePerMm * minRadiusMm, 0.0, 1.0 ), lutHeight );
}

// The penumbra LUT: visibility column, log-width row (node_groups/skin_light_mix.py), explicit bilinear, or
// one filtered fetch as skinLutFiltered where the device filters float32 (SKIN_FLOAT_LINEAR).
// axes: (min width mm, max width mm); size: (width, height) texels.
vec3 skinShadowLut( sampler2D table, vec2 size, vec2 axes, float visibility, float penumbraMm ) {
	float w = clamp( penumbraMm, axes.x, axes.y );
	float rowCoord = clamp( log( w / axes.x ) / log( axes.y / axes.x ), 0.0, 1.0 );
	#ifdef SKIN_FLOAT_LINEAR
		vec2 position = vec2( clamp( visibility, 0.0, 1.0 ), rowCoord ) * ( size - 1.0 );
		return textureLod( table, ( position + 0.5 ) / size, 0.0 ).rgb;
	#else
		return skinBilinearTaps( table, skinTexel( clamp( visibility, 0.0, 1.0 ), size.x ), skinTexel( rowCoord, size.y ) );
	#endif
}

// Algorithm 1 (Green's wrap lighting, node_groups/skin_wrap_lighting.py): the diffuse colour per unit light
// (before the albedo), max(wrapped, 0) + the terminator tint.
vec3 skinWrapDiffuse( float ndotl, float wrap, float scatterWidth, vec3 scatterColor ) {
	float wrapped = ( ndotl + wrap ) / ( wrap + 1.0 );
	float scatter = skinSmoothstep( 0.0, scatterWidth, wrapped ) * skinSmoothstep( scatterWidth * 2.0, scatterWidth, wrapped );
	return vec3( max( wrapped, 0.0 ) ) + scatter * scatterColor;
}

// Schlick's Fresnel at skin's F0.
float skinSchlick( float cosine ) {
	float m = 1.0 - clamp( cosine, 0.0, 1.0 );
	float m2 = m * m;
	return SKIN_F0 + ( 1.0 - SKIN_F0 ) * m2 * m2 * m;
}

// One GGX lobe per unit radiance, Fresnel not included: pi D Vis saturate(N.L) (core.shading.ggx), alpha =
// roughness^2 widened by half the light's angular radius (radians), clamped to [1e-3, 1].
float skinGgx( float nl, float nv, float nh, float roughness, float angularRadius ) {
	float alpha = clamp( roughness * roughness + 0.5 * angularRadius, 1e-3, 1.0 );
	float a2 = alpha * alpha;
	nl = clamp( nl, 0.0, 1.0 );
	nv = clamp( nv, 1e-4, 1.0 );
	nh = clamp( nh, 0.0, 1.0 );
	float den = nh * nh * ( a2 - 1.0 ) + 1.0;
	float lv = sqrt( nv * nv * ( 1.0 - a2 ) + a2 );
	float ll = sqrt( nl * nl * ( 1.0 - a2 ) + a2 );
	float bottom = ( 2.0 * nl * lv + 2.0 * nv * ll ) * den * den;
	return bottom > 0.0 ? a2 * nl / bottom : 0.0;
}

// The two lobes' roughness (x, y) and the second's weight (z) at Lobe Split t (core.shading.lobe_roughnesses).
vec3 skinLobes( float roughness, float lobeSplit ) {
	return vec3( min( roughness * ( 1.0 + ( 0.75 - 1.0 ) * lobeSplit ), 1.0 ),
		min( roughness * ( 1.0 + ( 1.3 - 1.0 ) * lobeSplit ), 1.0 ), 0.15 * lobeSplit );
}

// The physical specular of one light per unit radiance (core.shading.physical_specular): the lobes mixed,
// times intensity x Schlick(V.H), clamped to 1.  Unit vectors.
float skinPhysicalSpecular( vec3 n, vec3 v, vec3 l, float roughness, float lobeSplit, float intensity, float angularRadius ) {
	vec3 h = normalize( v + l );
	float nl = dot( n, l ), nv = dot( n, v ), nh = dot( n, h );
	vec3 lobes = skinLobes( roughness, lobeSplit );
	// The second lobe only where it has a weight (Lobe Split > 0; the default 0 gives one lobe): mix(a, b, 0)
	// is a, so skipping it changes no value.
	float mixed = skinGgx( nl, nv, nh, lobes.x, angularRadius );
	if ( lobes.z > 0.0 ) mixed = mix( mixed, skinGgx( nl, nv, nh, lobes.y, angularRadius ), lobes.z );
	float fresnel = clamp( skinSchlick( dot( v, h ) ) * intensity, 0.0, 1.0 );
	return mixed * fresnel;
}

// Karis's fit of the split sum (A, B) (core.shading.environment_brdf).
vec2 skinEnvironmentBrdf( float roughness, float nv ) {
	nv = clamp( nv, 0.0, 1.0 );
	float r0 = 1.0 - roughness, r1 = -0.0275 * roughness + 0.0425;
	float r2 = -0.572 * roughness + 1.04, r3 = 0.022 * roughness - 0.04;
	float a004 = min( r0 * r0, exp2( -9.28 * nv ) ) * r0 + r1;
	return vec2( -1.04 * a004 + r2, 1.04 * a004 + r3 );
}

// A uniform world's reflection in the two lobes per unit world radiance (core.shading.world_specular).
float skinWorldSpecular( float nv, float roughness, float lobeSplit, float intensity ) {
	vec3 lobes = skinLobes( roughness, lobeSplit );
	vec2 ab0 = skinEnvironmentBrdf( lobes.x, nv );
	float mixed = min( SKIN_F0 * ab0.x + ab0.y, 1.0 );
	if ( lobes.z > 0.0 ) { // the second lobe, as skinPhysicalSpecular's
		vec2 ab1 = skinEnvironmentBrdf( lobes.y, nv );
		mixed = mix( mixed, min( SKIN_F0 * ab1.x + ab1.y, 1.0 ), lobes.z );
	}
	return mixed * intensity;
}

// The paper's Blinn-Phong: pow(saturate(N.H), 40 x 128 x shininess map) (Algorithm 2).
float skinPaperSpecular( vec3 n, vec3 v, vec3 l, float shininessMap ) {
	float nh = clamp( dot( n, normalize( v + l ) ), 0.0, 1.0 );
	return pow( nh, 40.0 * 128.0 * shininessMap );
}

// Light through a thin part (core.transmission.transmittance_from_code): diffusion through a slab with the
// constants of Cycles' calibrated walk.  From the filtered code c = exp(-d / code_mm), per channel at the
// pixel's albedo a (clamped to the fitted range): (m / l, C1, C2) = the quartics tail[0] a^4 + ... + tail[4],
// u = c ^ (code_mm (m / l) / (m k)), T = min(C1 u / (1 - C2 u^2), 1); m the profile's mean distance (mm), k
// the Scatter Scale.  model = (code_mm, albedo min, albedo max, unused); c <= 0 (no hit) gives 0.
#define SKIN_TAIL_TERMS 5
vec3 skinTailConstants( float a, vec3 tail[ SKIN_TAIL_TERMS ] ) {
	vec3 k = tail[ 0 ];
	for ( int i = 1; i < SKIN_TAIL_TERMS; i ++ ) k = k * a + tail[ i ];
	return k;
}
vec3 skinTransmittance( float code, vec3 albedo, float scatterScale, vec3 meanMm, vec4 model, vec3 tail[ SKIN_TAIL_TERMS ] ) {
	if ( code <= 0.0 ) return vec3( 0.0 );
	vec3 a = clamp( albedo, model.y, model.z );
	vec3 t;
	for ( int c = 0; c < 3; c ++ ) {
		vec3 k = skinTailConstants( a[ c ], tail );
		float u = pow( min( code, 1.0 ), model.x * k.x / ( meanMm[ c ] * max( scatterScale, 1e-3 ) ) );
		t[ c ] = min( k.y * u / ( 1.0 - k.z * u * u ), 1.0 );
	}
	return t;
}

// The code c = exp(-d / code_mm) of a thickness-map texel (decode as skinThicknessMm's): a texel in mm is
// encoded (no hit, d >= decode.z, gives 0) as the EEVEE material encodes a map baked before the code.
float skinThicknessCode( float texel, vec3 decode, float codeMm ) {
	if ( decode.x == 0.0 ) return texel >= decode.z ? 0.0 : exp( - max( texel, 0.0 ) / codeMm );
	return clamp( texel, 0.0, 1.0 );
}

// The thickness (mm) a thickness-map texel holds (schema 2's encodings): decode = (0: the texel is mm, or
// 1: the texel is c = exp(-d / code_mm); code_mm; no-hit mm).  c = 0 is no hit; d is capped at the no-hit
// value as the export's own decode (skin_shading/blender/gltf.py thickness_mm).
float skinThicknessMm( float texel, vec3 decode ) {
	if ( decode.x == 0.0 ) return texel;
	return texel > 0.0 ? min( - decode.y * log( texel ), decode.z ) : decode.z;
}

// A float map (the sidecars) read with bilinear filtering and repeat at uv (glTF's: v = 0 is the image's
// top row, texel row 0).  Where the device cannot filter 32-bit float textures (OES_texture_float_linear;
// SwiftShader can), the map is left unfiltered (useSkinMaterial) and its four texels fetched and blended.
vec4 skinMap( sampler2D map, vec2 uv ) {
	#ifdef SKIN_FLOAT_LINEAR
		return texture( map, uv );
	#else
		ivec2 size = textureSize( map, 0 );
		vec2 p = uv * vec2( size ) - 0.5;
		vec2 first = floor( p );
		vec2 f = p - first;
		ivec2 i0 = ivec2( first );
		ivec2 a = ( i0 % size + size ) % size;
		ivec2 b = ( ( i0 + 1 ) % size + size ) % size;
		vec4 t00 = texelFetch( map, ivec2( a.x, a.y ), 0 ), t10 = texelFetch( map, ivec2( b.x, a.y ), 0 );
		vec4 t01 = texelFetch( map, ivec2( a.x, b.y ), 0 ), t11 = texelFetch( map, ivec2( b.x, b.y ), 0 );
		return mix( mix( t00, t10, f.x ), mix( t01, t11, f.x ), f.y );
	#endif
}

// The three softened normals in tangent space (rgb * 2 - 1) from their two packed texels (SkinMaterial.js
// packSoftenedNormals): redGreen = (red xy, green xy), blueGreenZ = (blue xyz, green z), as stored (in
// [0, 1]); red's z rebuilt as sqrt(1 - x^2 - y^2), exact for a unit normal with z >= 0.
void skinSoftenedNormals( vec4 redGreen, vec4 blueGreenZ, out vec3 red, out vec3 green, out vec3 blue ) {
	vec4 rg = redGreen * 2.0 - 1.0;
	vec4 bg = blueGreenZ * 2.0 - 1.0;
	red = vec3( rg.xy, sqrt( max( 1.0 - dot( rg.xy, rg.xy ), 0.0 ) ) );
	green = vec3( rg.zw, bg.w );
	blue = bg.xyz;
}

float skinBackIrradiance( float ndotl, float wrap ) {
	return clamp( ( wrap - ndotl ) / ( 1.0 + wrap ), 0.0, 1.0 );
}
`;
