"""Everything that touches bpy: node groups, images, lights, materials, renders."""
