// The MuJoCo rpath build script, shared with worker/env (see there).
include!("../env/build.rs");
