# Builds drwkv's kernels (the same csrc/ sources as setup.py) as a shared library against the
# installed torch, plus the C++ tests run by ctest.
#
#   cmake -S . -B build/ctest -DCMAKE_PREFIX_PATH="$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')" \
#         -DEIGEN_INCLUDE_DIR=<folder containing Eigen/Core> -DPython3_EXECUTABLE="$(command -v python)"
#   cmake --build build/ctest -j2 && (cd build/ctest && ctest --output-on-failure)
cmake_minimum_required(VERSION 3.18)
project(drwkv_kernels LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Torch REQUIRED)
# ops.cpp also holds the Python module entry point of drwkv._C, so the library needs libpython.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development)

set(EIGEN_INCLUDE_DIR "" CACHE PATH "Folder containing Eigen/Core (e.g. site-packages/cmeel.prefix/include/eigen3)")
if(NOT EXISTS "${EIGEN_INCLUDE_DIR}/Eigen/Core")
  message(FATAL_ERROR "EIGEN_INCLUDE_DIR='${EIGEN_INCLUDE_DIR}' has no Eigen/Core: pip install cmeel-eigen and pass "
                      "-DEIGEN_INCLUDE_DIR=<site-packages>/cmeel.prefix/include/eigen3")
endif()

# As in setup.py: -march=native unless a portable build is asked for.
option(DRWKV_PORTABLE "Build for x86-64-v3 instead of the build machine" OFF)
if(DRWKV_PORTABLE)
  set(DRWKV_ARCH_FLAG -march=x86-64-v3)
else()
  set(DRWKV_ARCH_FLAG -march=native)
endif()

# Every op's folder (csrc/<op>/*.cpp) and the registration (csrc/ops.cpp); csrc/tests/ holds the tests.
file(GLOB DRWKV_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/csrc/*.cpp" "${CMAKE_CURRENT_SOURCE_DIR}/csrc/*/*.cpp")
list(FILTER DRWKV_SOURCES EXCLUDE REGEX "/csrc/tests/")
add_library(drwkv_kernels SHARED ${DRWKV_SOURCES})
target_include_directories(drwkv_kernels PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/csrc" "${EIGEN_INCLUDE_DIR}")
target_compile_options(drwkv_kernels PRIVATE -O3 -fopenmp ${DRWKV_ARCH_FLAG} -DEIGEN_NO_DEBUG)
# -fopenmp rather than FindOpenMP's full library path: at run time libgomp.so.1 then resolves, through
# torch's RPATH, to the copy torch ships and loads itself, so the kernels and torch share one OpenMP runtime.
target_link_libraries(drwkv_kernels PUBLIC ${TORCH_LIBRARIES} Python3::Python -fopenmp)

enable_testing()
add_executable(test_kernels csrc/tests/test_kernels.cpp)
target_compile_options(test_kernels PRIVATE -O2)
target_link_libraries(test_kernels PRIVATE drwkv_kernels)
add_test(NAME test_kernels COMMAND test_kernels)
add_executable(test_wkv7 csrc/tests/test_wkv7.cpp)
target_compile_options(test_wkv7 PRIVATE -O2)
target_link_libraries(test_wkv7 PRIVATE drwkv_kernels)
add_test(NAME test_wkv7 COMMAND test_wkv7)
