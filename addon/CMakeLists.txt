# The Blender add-on zips in <build>/dist (target moebius_addon, part of the default build):
#   moebius_deform.zip                     legacy add-on, moebius vendored inside (Blender 3.4+)
#   moebius_deform-<version>-<platform>.zip extension with the moebius wheel (Blender 4.2+)
if(NOT MOEBIUS_BUILD_PYTHON)
  message(STATUS "MOEBIUS_BUILD_PYTHON is off: the Blender add-on zips are not built")
  return()
endif()

set(MOEBIUS_DIST_DIR ${CMAKE_BINARY_DIR}/dist)
file(GLOB MOEBIUS_ADDON_FILES CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/moebius_deform/*.py
  ${CMAKE_CURRENT_SOURCE_DIR}/moebius_deform/blender_manifest.toml)

add_custom_command(
  OUTPUT ${MOEBIUS_DIST_DIR}/moebius_deform.zip
  COMMAND ${Python_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/package.py
    --python-dir ${CMAKE_BINARY_DIR}/python --out ${MOEBIUS_DIST_DIR}
    --version ${PROJECT_VERSION}
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/package.py ${MOEBIUS_ADDON_FILES} ${MOEBIUS_PY_FILES}
    _native moebius_python_package
  COMMENT "Packing the Blender add-on and extension zips into ${MOEBIUS_DIST_DIR}"
  VERBATIM)
add_custom_target(moebius_addon ALL DEPENDS ${MOEBIUS_DIST_DIR}/moebius_deform.zip)
