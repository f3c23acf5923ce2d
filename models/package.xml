<?xml version="1.0"?>
<package format="2">
  <name>scancell</name>
  <version>0.1.0</version>
  <description>Models of the scancell robot + rotary-table laser scanning cell.</description>
  <maintainer email="maintainers@scancell.invalid">scancell maintainers</maintainer>
  <license>BSD-3-Clause</license>
</package>
