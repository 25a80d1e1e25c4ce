<?xml version="1.0"?>
<package format="2">
  <name>drake_shapeservo</name>
  <version>0.1.0</version>
  <description>
    Models for drake_shapeservo: the project's own UR3 (CB3) arm with a
    simple two-finger gripper, built from primitive shapes. The package root
    is this models/ directory, so package://drake_shapeservo/ur3/ur3.urdf
    names models/ur3/ur3.urdf.
  </description>
  <maintainer email="drake_shapeservo@example.com">drake_shapeservo</maintainer>
  <license>BSD-3-Clause</license>
</package>
