// Runs one check in headless Chromium (puppeteer-core, /usr/bin/chromium): node drive.mjs URL JOB.json OUT.json
// JOB: a list of {"call": "renderCase" | "probe", "args": {...}} on the check page, or {"visit": "viewer.html?model=..."}
// (another page, its window.viewerState); prints nothing, writes the answers to OUT.
import fs from 'node:fs';
import puppeteer from 'puppeteer-core';

const [ url, jobPath, outPath ] = process.argv.slice( 2 );
const jobs = JSON.parse( fs.readFileSync( jobPath, 'utf8' ) );
const browser = await puppeteer.launch( {
	executablePath: process.env.SKIN_CHROMIUM || '/usr/bin/chromium',
	headless: true,
	args: [ '--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist' ],
} );
const messages = [];
try {
	const page = await browser.newPage();
	page.on( 'console', ( m ) => messages.push( `${m.type()}: ${m.text()}` ) );
	page.on( 'pageerror', ( e ) => messages.push( `pageerror: ${e.message}` ) );
	await page.goto( url, { waitUntil: 'load' } );
	await page.waitForFunction( 'window.checkReady === true', { timeout: 60000 } );
	const results = [];
	for ( const job of jobs ) {
		if ( job.visit ) {
			// Another page (the viewer, `visit` relative to the check page's URL), small, until it has shown
			// its first frame or refused the file; its window.viewerState is the answer.
			const other = await browser.newPage();
			other.on( 'console', ( m ) => messages.push( `${m.type()}: ${m.text()}` ) );
			other.on( 'pageerror', ( e ) => messages.push( `pageerror: ${e.message}` ) );
			const [ width, height ] = job.viewport || [ 256, 256 ];
			await other.setViewport( { width, height } );
			await other.goto( new URL( job.visit, url ).href, { waitUntil: 'load' } );
			await other.waitForFunction( 'window.viewerState && ( ! window.viewerState.opened || window.viewerState.frames > 0 )', { timeout: 60000 } );
			const state = await other.evaluate( () => ( { ...window.viewerState, shown: document.getElementById( 'notes' ).innerText } ) );
			// `screenshot`: the canvas alone (the panel hidden), as a base64 PNG.
			if ( job.screenshot ) await other.evaluate( () => { document.getElementById( 'panel' ).style.display = 'none'; } );
			if ( job.screenshot ) state.screenshot = await ( await other.$( 'canvas' ) ).screenshot( { encoding: 'base64' } );
			results.push( state );
			await other.close();
			continue;
		}
		results.push( await page.evaluate( ( call, args ) => window[ call ]( args ), job.call, job.args ) );
	}
	const info = await page.evaluate( () => {
		const gl = document.createElement( 'canvas' ).getContext( 'webgl2' );
		const debug = gl.getExtension( 'WEBGL_debug_renderer_info' );
		return { renderer: debug ? gl.getParameter( debug.UNMASKED_RENDERER_WEBGL ) : gl.getParameter( gl.RENDERER ), userAgent: navigator.userAgent };
	} );
	fs.writeFileSync( outPath, JSON.stringify( { results, info, messages } ) );
} catch ( error ) {
	fs.writeFileSync( outPath, JSON.stringify( { error: String( error.stack || error ), messages } ) );
	process.exitCode = 1;
} finally {
	await browser.close();
}
