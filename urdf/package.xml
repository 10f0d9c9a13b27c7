<?xml version="1.0"?>
<package format="2">
  <name>stap_drake_models</name>
  <version>0.1.0</version>
  <description>Arm models used by stap_drake: the planar 7-DoF arm of the STAP paper (Table 1) and the spatial KUKA LBR iiwa 14 R820 (public kinematics).</description>
  <maintainer email="stap-drake@example.invalid">stap_drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
