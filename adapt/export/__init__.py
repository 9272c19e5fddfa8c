"""What an adapted head is written as: the baked texture, glTF with the rig's morph targets and
ARKit shapes, OBJ, the output folder and its preview, offline animation and the viewer."""
