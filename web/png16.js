// A PNG decoder for the sidecars (8- or 16-bit grey, grey + alpha, RGB, RGBA; not interlaced), returning
// float32 RGBA in [0, 1], file rows top first.  Chromium decodes a 16-bit PNG given to WebGL through an
// <img> to half floats (11 significant bits: 2.4e-4 off at 0.5-1, measured by tests/test_web.py), so the
// 16-bit maps and LUTs are decoded here and uploaded as float data.

async function inflate( bytes ) {
	const stream = new Blob( [ bytes ] ).stream().pipeThrough( new DecompressionStream( 'deflate' ) );
	return new Uint8Array( await new Response( stream ).arrayBuffer() );
}

function paeth( a, b, c ) {
	const p = a + b - c, pa = Math.abs( p - a ), pb = Math.abs( p - b ), pc = Math.abs( p - c );
	return pa <= pb && pa <= pc ? a : ( pb <= pc ? b : c );
}

export async function decodePng( buffer ) {
	const data = new Uint8Array( buffer );
	const view = new DataView( buffer );
	const signature = [ 137, 80, 78, 71, 13, 10, 26, 10 ];
	if ( ! signature.every( ( b, i ) => data[ i ] === b ) ) throw new Error( 'not a PNG file' );
	let offset = 8, width = 0, height = 0, depth = 0, colorType = 0, interlace = 0;
	const parts = [];
	while ( offset < data.length ) {
		const length = view.getUint32( offset );
		const type = String.fromCharCode( ...data.subarray( offset + 4, offset + 8 ) );
		const body = data.subarray( offset + 8, offset + 8 + length );
		if ( type === 'IHDR' ) {
			width = view.getUint32( offset + 8 ); height = view.getUint32( offset + 12 );
			depth = body[ 8 ]; colorType = body[ 9 ]; interlace = body[ 12 ];
		} else if ( type === 'IDAT' ) parts.push( body );
		else if ( type === 'IEND' ) break;
		offset += 12 + length;
	}
	const channels = { 0: 1, 2: 3, 4: 2, 6: 4 }[ colorType ];
	if ( ! channels || ( depth !== 8 && depth !== 16 ) || interlace ) throw new Error( `unsupported PNG (colour type ${colorType}, ${depth} bits, interlace ${interlace})` );
	const joined = new Uint8Array( parts.reduce( ( n, p ) => n + p.length, 0 ) );
	parts.reduce( ( at, p ) => ( joined.set( p, at ), at + p.length ), 0 );
	const raw = await inflate( joined );
	const bytesPerPixel = channels * depth / 8, stride = width * bytesPerPixel;
	const rows = new Uint8Array( height * stride );
	for ( let y = 0; y < height; y ++ ) {
		const filter = raw[ y * ( stride + 1 ) ];
		const line = raw.subarray( y * ( stride + 1 ) + 1, ( y + 1 ) * ( stride + 1 ) );
		const out = rows.subarray( y * stride, ( y + 1 ) * stride );
		const up = y > 0 ? rows.subarray( ( y - 1 ) * stride, y * stride ) : new Uint8Array( stride );
		for ( let x = 0; x < stride; x ++ ) {
			const a = x >= bytesPerPixel ? out[ x - bytesPerPixel ] : 0, b = up[ x ], c = x >= bytesPerPixel ? up[ x - bytesPerPixel ] : 0;
			const predictor = [ 0, a, b, ( a + b ) >> 1, paeth( a, b, c ) ][ filter ];
			if ( predictor === undefined ) throw new Error( `bad PNG filter ${filter}` );
			out[ x ] = ( line[ x ] + predictor ) & 255;
		}
	}
	const scale = depth === 16 ? 1 / 65535 : 1 / 255;
	const pixels = new Float32Array( width * height * 4 );
	for ( let i = 0; i < width * height; i ++ ) {
		const value = ( k ) => depth === 16 ? ( ( rows[ ( i * channels + k ) * 2 ] << 8 ) | rows[ ( i * channels + k ) * 2 + 1 ] ) * scale : rows[ i * channels + k ] * scale;
		const grey = channels <= 2;
		pixels[ i * 4 ] = value( 0 );
		pixels[ i * 4 + 1 ] = grey ? value( 0 ) : value( 1 );
		pixels[ i * 4 + 2 ] = grey ? value( 0 ) : value( 2 );
		pixels[ i * 4 + 3 ] = channels === 4 ? value( 3 ) : ( channels === 2 ? value( 1 ) : 1 );
	}
	return { width, height, pixels };
}
