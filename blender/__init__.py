"""The Blender library the operators, the CLI and the tests share: its data schema, bodies and what the Body panel
does to them, Fit to Scan's and Track Sequence's work, armature I/O, actions, retargeting and the skin check,
contact sheets, the model cache and the render stage. Importing this package registers nothing and changes
nothing."""
