# impls/cpp/src: the pybind11 module emps_cpp (variants cpp-classic, openmp-classic, cpp,
# openmp). tuned_serial.cpp and tuned_omp.cpp compile the same source (emps_tuned.hpp),
# classic.cpp and classic_omp.cpp another (emps_classic.hpp), the second of each pair with
# the OpenMP flags; a compiler without OpenMP only drops the two OpenMP variants.
# Flags: -O3 for every source, no fast-math; FP contraction off so that a -march with
# FMA cannot change the arithmetic; -fno-math-errno (sqrt of a negative number sets no
# errno, which lets the weight loops use the vector sqrt; the results are the same);
# EMPS_CPP_NATIVE=ON adds -march=native.
option(EMPS_CPP_NATIVE "compile emps_cpp with -march=native" OFF)

pybind11_add_module(emps_cpp MODULE module.cpp classic.cpp tuned_serial.cpp)

set(EMPS_CPP_OPTS "")
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang|IntelLLVM")
  list(APPEND EMPS_CPP_OPTS -O3 -ffp-contract=off -fno-math-errno -Wno-unknown-pragmas)
  if(EMPS_CPP_NATIVE)
    list(APPEND EMPS_CPP_OPTS -march=native)
  endif()
elseif(MSVC)
  list(APPEND EMPS_CPP_OPTS /O2 /fp:precise)
endif()
target_compile_options(emps_cpp PRIVATE ${EMPS_CPP_OPTS})

find_package(OpenMP COMPONENTS CXX)
set(EMPS_OPENMP_FLAGS_STR "")
if(OpenMP_CXX_FOUND)
  target_sources(emps_cpp PRIVATE tuned_omp.cpp classic_omp.cpp)
  # OpenMP flags on the *_omp.cpp units only: the serial variants must not see them
  separate_arguments(_omp_flags NATIVE_COMMAND "${OpenMP_CXX_FLAGS}")
  set_source_files_properties(tuned_omp.cpp classic_omp.cpp PROPERTIES COMPILE_OPTIONS "${_omp_flags}")
  target_link_libraries(emps_cpp PRIVATE ${OpenMP_CXX_LIBRARIES})
  target_link_options(emps_cpp PRIVATE ${_omp_flags})
  target_compile_definitions(emps_cpp PRIVATE EMPS_HAVE_OPENMP=1)
  set(EMPS_OPENMP_FLAGS_STR "${OpenMP_CXX_FLAGS}")
  set(EMPS_OPENMP_REASON "")
  message(STATUS "emps_cpp: OpenMP ${OpenMP_CXX_VERSION} (${OpenMP_CXX_FLAGS})")
else()
  set(EMPS_OPENMP_REASON "CMake found no OpenMP for ${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION}")
  message(STATUS "emps_cpp: no OpenMP; the openmp and openmp-classic variants will be unavailable")
endif()

string(TOUPPER "${CMAKE_BUILD_TYPE}" _bt)
list(JOIN EMPS_CPP_OPTS " " _opts)
string(STRIP "${CMAKE_CXX_FLAGS} ${CMAKE_CXX_FLAGS_${_bt}} ${_opts} -std=c++17" EMPS_CXX_FLAGS_STR)
configure_file(build_info.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/build_info.hpp @ONLY)
target_include_directories(emps_cpp PRIVATE ${CMAKE_CURRENT_BINARY_DIR} ${CMAKE_CURRENT_SOURCE_DIR})

install(TARGETS emps_cpp LIBRARY DESTINATION emps_bench)
