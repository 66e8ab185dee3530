# Firmware-style example: a 500 Hz loop linking the generated static library of one robot.
#
#   cmake -S examples -B build/fw [-DROBOT=carleton] [-DCARLETON_REAL_FLOAT=ON]
#   cmake --build build/fw && build/fw/firmware_loop 5 craig
#
# The library comes from generated/${ROBOT}/CMakeLists.txt (regenerate it with `modelgen build`).
cmake_minimum_required(VERSION 3.13)
project(pyadapt_firmware_example LANGUAGES C)

set(PYADAPT_ROOT "${CMAKE_CURRENT_LIST_DIR}/.." CACHE PATH
    "pyadapt checkout (holds csrc/ and generated/)")
set(ROBOT "carleton" CACHE STRING "robot under generated/ to run")
set(PYADAPT_CSRC_DIR "${PYADAPT_ROOT}/csrc" CACHE PATH "pyadapt csrc/ folder")
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()

set(ROBOT_DIR "${PYADAPT_ROOT}/generated/${ROBOT}")
if(NOT EXISTS "${ROBOT_DIR}/CMakeLists.txt")
    message(FATAL_ERROR "${ROBOT_DIR}/CMakeLists.txt not found: run `modelgen build` first "
                        "or set ROBOT / PYADAPT_ROOT")
endif()
add_subdirectory("${ROBOT_DIR}" "${CMAKE_CURRENT_BINARY_DIR}/${ROBOT}_pyadapt")

string(TOUPPER "${ROBOT}" ROBOT_UPPER)
add_executable(firmware_loop firmware_loop.c)
target_compile_definitions(firmware_loop PRIVATE
    ROBOT=${ROBOT}
    ROBOT_UPPER=${ROBOT_UPPER}
    "ROBOT_HEADER=\"${ROBOT}_defaults.h\"")
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(firmware_loop PRIVATE
        -Wall -Wextra -Werror -pedantic -Wdouble-promotion -Wfloat-equal)
endif()
set_target_properties(firmware_loop PROPERTIES
    C_STANDARD 99
    C_STANDARD_REQUIRED ON
    C_EXTENSIONS OFF)
# PYADAPT_CSRC_DIR (pa_prefilter.h) comes with the library's PUBLIC include directories.
target_link_libraries(firmware_loop PRIVATE ${ROBOT}_pyadapt m)
find_library(PYADAPT_RT_LIBRARY rt)   # clock_nanosleep lives in librt on glibc < 2.17
if(PYADAPT_RT_LIBRARY)
    target_link_libraries(firmware_loop PRIVATE ${PYADAPT_RT_LIBRARY})
endif()
