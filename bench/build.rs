// The same rpath and libtorch_cuda link arguments as inspector-core's binaries and tests
// (a build script's link arguments only reach its own package's targets).
include!("../inspector-core/build.rs");
