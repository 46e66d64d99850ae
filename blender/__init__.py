"""Blender helpers shared by the operators, the CLI and the tests: bodies, armature I/O, actions,
the model cache and the render stage. Importing this package registers nothing and changes nothing."""
