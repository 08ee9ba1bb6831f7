#!/bin/sh
# Build regrasp_cell_interfaces (ament_cmake + rosidl) from the ROS 2 wheels and install it into
# the venv prefix, which is an ament prefix, with the C and Python type supports only (what rclpy,
# the ROS 2 command-line tools and the bag tools use). Usage: tools/build-interfaces.sh VENV
set -eu
venv=$(cd "$1" && pwd)
src=$(cd "$(dirname "$0")/../interfaces/regrasp_cell_interfaces" && pwd)
build="$(dirname "$src")/../build/interfaces"
mkdir -p "$build"
cd "$build"
PATH="$venv/bin:$PATH" CMAKE_PREFIX_PATH="$venv" cmake "$src" \
  -DCMAKE_INSTALL_PREFIX="$venv" -DPython3_EXECUTABLE="$venv/bin/python" \
  -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release -DPYTHON_TYPESUPPORTS_ONLY=ON >cmake.log 2>&1 || { tail -40 cmake.log; exit 1; }
PATH="$venv/bin:$PATH" cmake --build . -j 2 >build.log 2>&1 || { tail -40 build.log; exit 1; }
cmake --install . >install.log 2>&1 || { tail -40 install.log; exit 1; }
echo "regrasp_cell_interfaces installed into $venv"
