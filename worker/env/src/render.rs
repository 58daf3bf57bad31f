//! Offscreen camera rendering: MuJoCo's own renderer (`mjv_updateScene`, `mjr_render`,
//! `mjr_readPixels`) in a headless EGL context, the way robosuite renders LIBERO's camera
//! observations.
//!
//! The EGL context comes from `libEGL.so.1`, opened at run time (no link-time GL dependency) with
//! `RTLD_GLOBAL`, because MuJoCo's GL loader finds `eglGetProcAddress` in the global symbol scope.
//! The display is the first EGL *device* that initialises (`EGL_EXT_platform_device`), as
//! MuJoCo's Python `egl` backend picks it: the vendor driver on GPU machines, Mesa's software
//! rasteriser (llvmpipe) elsewhere. `MUJOCO_EGL_DEVICE_ID` picks another device.
//!
//! Like the rest of the MuJoCo C API, all of this is `unsafe`; every block states why it holds.
//! A [`Renderer`] makes its context current for each frame and releases it afterwards, so an
//! env (and its renderer) may move between threads between frames.

use std::ffi::{CStr, CString, c_char, c_void};
use std::sync::OnceLock;

use mujoco_rs::mujoco_c::{
    self as c, mjrContext, mjrRect, mjtObj, mjvCamera, mjvOption, mjvPerturb, mjvScene,
};

use crate::error::{EnvError, Result};
use crate::sim::Sim;

/// The Debian packages that provide a software EGL vendor on a machine without a GPU driver.
pub const MESA_EGL_PACKAGES: &str = "libegl1 libegl-mesa0 libgl1-mesa-dri";

/// robosuite's scene size for offscreen rendering (`MjRenderContext`, `maxgeom=1000`); LIBERO
/// scenes have a few hundred visual geoms.
const MAX_GEOM: i32 = 1000;

/// An RGB image, rows top to bottom, 3 bytes per pixel (uint8 HWC).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// A black image.
    pub fn new(width: usize, height: usize) -> Image {
        Image {
            width,
            height,
            rgb: vec![0; width * height * 3],
        }
    }

    /// The pixel at row `r`, column `c`.
    pub fn pixel(&self, r: usize, c: usize) -> [u8; 3] {
        let i = 3 * (r * self.width + c);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

// ---------------------------------------------------------------------------------------------
// A minimal EGL binding: only the calls a headless, surfaceless context needs.

type EglDisplay = *mut c_void;
type EglConfig = *mut c_void;
type EglContext = *mut c_void;
type EglDevice = *mut c_void;
type EglInt = i32;
type EglBool = u32;

const EGL_SUCCESS: EglInt = 0x3000;
const EGL_NONE: EglInt = 0x3038;
const EGL_RED_SIZE: EglInt = 0x3024;
const EGL_GREEN_SIZE: EglInt = 0x3023;
const EGL_BLUE_SIZE: EglInt = 0x3022;
const EGL_ALPHA_SIZE: EglInt = 0x3021;
const EGL_DEPTH_SIZE: EglInt = 0x3025;
const EGL_STENCIL_SIZE: EglInt = 0x3026;
const EGL_COLOR_BUFFER_TYPE: EglInt = 0x303F;
const EGL_RGB_BUFFER: EglInt = 0x308E;
const EGL_SURFACE_TYPE: EglInt = 0x3033;
const EGL_PBUFFER_BIT: EglInt = 0x0001;
const EGL_RENDERABLE_TYPE: EglInt = 0x3040;
const EGL_OPENGL_BIT: EglInt = 0x0008;
const EGL_OPENGL_API: u32 = 0x30A2;
const EGL_PLATFORM_DEVICE_EXT: u32 = 0x313F;
const EGL_VENDOR: EglInt = 0x3053;

struct Egl {
    /// Keeps libEGL loaded for the life of the process (the struct lives in a `OnceLock`).
    _lib: libloading::os::unix::Library,
    get_error: unsafe extern "C" fn() -> EglInt,
    initialize: unsafe extern "C" fn(EglDisplay, *mut EglInt, *mut EglInt) -> EglBool,
    bind_api: unsafe extern "C" fn(u32) -> EglBool,
    choose_config: unsafe extern "C" fn(
        EglDisplay,
        *const EglInt,
        *mut EglConfig,
        EglInt,
        *mut EglInt,
    ) -> EglBool,
    create_context:
        unsafe extern "C" fn(EglDisplay, EglConfig, EglContext, *const EglInt) -> EglContext,
    destroy_context: unsafe extern "C" fn(EglDisplay, EglContext) -> EglBool,
    make_current: unsafe extern "C" fn(EglDisplay, *mut c_void, *mut c_void, EglContext) -> EglBool,
    query_string: unsafe extern "C" fn(EglDisplay, EglInt) -> *const c_char,
    get_proc_address: unsafe extern "C" fn(*const c_char) -> *mut c_void,
}

/// The process-wide EGL state: the library and one initialised display with its config.
struct EglDisplayState {
    egl: Egl,
    display: EglDisplay,
    config: EglConfig,
    vendor: String,
}

// SAFETY: EGL displays and configs are process-wide handles, valid on every thread (EGL 1.4 §3.2);
// only contexts are bound to a thread, and those are made current per frame by their owner.
unsafe impl Send for EglDisplayState {}
// SAFETY: as above; the struct is immutable after initialisation.
unsafe impl Sync for EglDisplayState {}

fn no_egl(why: impl std::fmt::Display) -> EnvError {
    EnvError::Render(format!(
        "no usable EGL for headless rendering ({why}): install Mesa's EGL vendor \
         (Debian: apt-get install {MESA_EGL_PACKAGES}; `make setup` does this) or a GPU driver with EGL"
    ))
}

fn egl() -> Result<&'static EglDisplayState> {
    static STATE: OnceLock<std::result::Result<EglDisplayState, String>> = OnceLock::new();
    STATE
        .get_or_init(|| open_egl().map_err(|e| e.to_string()))
        .as_ref()
        .map_err(|e| EnvError::Render(e.clone()))
}

fn open_egl() -> Result<EglDisplayState> {
    use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
    // SAFETY: loading libEGL runs only its (and glvnd's) initialisers, which have no
    // preconditions. RTLD_GLOBAL: MuJoCo resolves eglGetProcAddress from the global scope.
    let lib = unsafe { Library::open(Some("libEGL.so.1"), RTLD_NOW | RTLD_GLOBAL) }
        .map_err(|e| no_egl(format!("cannot load libEGL.so.1: {e}")))?;
    macro_rules! sym {
        ($name:literal) => {
            // SAFETY: the symbol has the EGL 1.5 signature of the field it is stored in.
            *unsafe { lib.get(concat!($name, "\0").as_bytes()) }
                .map_err(|e| no_egl(format!("libEGL lacks {}: {e}", $name)))?
        };
    }
    let egl = Egl {
        get_error: sym!("eglGetError"),
        initialize: sym!("eglInitialize"),
        bind_api: sym!("eglBindAPI"),
        choose_config: sym!("eglChooseConfig"),
        create_context: sym!("eglCreateContext"),
        destroy_context: sym!("eglDestroyContext"),
        make_current: sym!("eglMakeCurrent"),
        query_string: sym!("eglQueryString"),
        get_proc_address: sym!("eglGetProcAddress"),
        _lib: lib,
    };
    let ext = |name: &str| {
        let n = CString::new(name).expect("BUG: EGL names have no NUL");
        // SAFETY: eglGetProcAddress takes any NUL-terminated name and returns NULL if unknown.
        let p = unsafe { (egl.get_proc_address)(n.as_ptr()) };
        (!p.is_null()).then_some(p)
    };
    type QueryDevices = unsafe extern "C" fn(EglInt, *mut EglDevice, *mut EglInt) -> EglBool;
    type PlatformDisplay = unsafe extern "C" fn(u32, *mut c_void, *const EglInt) -> EglDisplay;
    let (Some(qd), Some(pd)) = (ext("eglQueryDevicesEXT"), ext("eglGetPlatformDisplayEXT")) else {
        return Err(no_egl(
            "Enumerating devices is not supported by the EGL instance (no EGL vendor library)",
        ));
    };
    // SAFETY: both pointers came from eglGetProcAddress for exactly these extension functions.
    let (query_devices, platform_display): (QueryDevices, PlatformDisplay) = unsafe {
        (
            std::mem::transmute::<*mut c_void, QueryDevices>(qd),
            std::mem::transmute::<*mut c_void, PlatformDisplay>(pd),
        )
    };
    let mut devices = [std::ptr::null_mut(); 16];
    let mut n = 0;
    // SAFETY: the buffer holds 16 handles, as passed.
    let ok = unsafe { query_devices(16, devices.as_mut_ptr(), &mut n) };
    if ok == 0 || n <= 0 {
        return Err(no_egl("EGL found no devices"));
    }
    let wanted: Option<usize> = std::env::var("MUJOCO_EGL_DEVICE_ID")
        .ok()
        .and_then(|s| s.parse().ok());
    let mut display = std::ptr::null_mut();
    for (i, &dev) in devices[..n as usize].iter().enumerate() {
        if wanted.is_some_and(|w| w != i) {
            continue;
        }
        // SAFETY: `dev` is a device handle EGL just returned; no attributes.
        let d = unsafe { platform_display(EGL_PLATFORM_DEVICE_EXT, dev, std::ptr::null()) };
        if d.is_null() {
            continue;
        }
        let (mut major, mut minor) = (0, 0);
        // SAFETY: a display handle from eglGetPlatformDisplayEXT.
        if unsafe { (egl.initialize)(d, &mut major, &mut minor) } != 0 {
            display = d;
            break;
        }
    }
    if display.is_null() {
        // SAFETY: no preconditions.
        let code = unsafe { (egl.get_error)() };
        return Err(no_egl(format!(
            "none of {n} EGL devices initialised (EGL error {code:#x})"
        )));
    }
    let attribs = [
        EGL_RED_SIZE,
        8,
        EGL_GREEN_SIZE,
        8,
        EGL_BLUE_SIZE,
        8,
        EGL_ALPHA_SIZE,
        8,
        EGL_DEPTH_SIZE,
        24,
        EGL_STENCIL_SIZE,
        8,
        EGL_COLOR_BUFFER_TYPE,
        EGL_RGB_BUFFER,
        EGL_SURFACE_TYPE,
        EGL_PBUFFER_BIT,
        EGL_RENDERABLE_TYPE,
        EGL_OPENGL_BIT,
        EGL_NONE,
    ];
    let mut config = std::ptr::null_mut();
    let mut found = 0;
    // SAFETY: an initialised display, an EGL_NONE-terminated attribute list, room for 1 config.
    let ok = unsafe { (egl.choose_config)(display, attribs.as_ptr(), &mut config, 1, &mut found) };
    if ok == 0 || found < 1 {
        return Err(no_egl("no RGBA8/depth24/stencil8 OpenGL config"));
    }
    // SAFETY: an initialised display; EGL_VENDOR is a valid name; the string is static.
    let vendor = unsafe {
        let p = (egl.query_string)(display, EGL_VENDOR);
        if p.is_null() {
            String::new()
        } else {
            CStr::from_ptr(p).to_string_lossy().into_owned()
        }
    };
    Ok(EglDisplayState {
        egl,
        display,
        config,
        vendor,
    })
}

// ---------------------------------------------------------------------------------------------

/// MuJoCo's offscreen renderer for a set of the model's fixed cameras at one resolution.
///
/// Built for one model (it uploads the model's meshes and textures) and used with data of that
/// model. The scene's own visual settings (lights, shadows, multisampling, headlight) apply, as
/// they do in robosuite, with robosuite's one change to MuJoCo's default options: collision
/// geoms (group 0) are not drawn. Which *sites* show is the model's `site_rgba` (negative alpha
/// hides), which [`crate::LiberoEnv`] sets as LIBERO does.
pub struct Renderer {
    context: EglContext,
    scene: Box<mjvScene>,
    con: Box<mjrContext>,
    opt: Box<mjvOption>,
    pert: Box<mjvPerturb>,
    cameras: Vec<(String, i32)>,
    width: usize,
    height: usize,
    raw: Vec<u8>,
}

// SAFETY: the renderer owns its EGL context and MuJoCo render structures exclusively; the context
// is made current on the calling thread for each frame and released afterwards, so it is never
// current on two threads.
unsafe impl Send for Renderer {}

impl Renderer {
    /// A renderer for `cameras` (names of fixed cameras in the scene) at `width × height`.
    pub fn new(sim: &Sim, cameras: &[&str], width: usize, height: usize) -> Result<Renderer> {
        let state = egl()?;
        let egl = &state.egl;
        let mut ids = Vec::with_capacity(cameras.len());
        for name in cameras {
            let id = sim.id(mjtObj::mjOBJ_CAMERA, name)?;
            ids.push((name.to_string(), id as i32));
        }
        // SAFETY: binding the API has no preconditions.
        if unsafe { (egl.bind_api)(EGL_OPENGL_API) } == 0 {
            return Err(no_egl("the EGL vendor has no desktop OpenGL"));
        }
        // SAFETY: display and config are initialised; no share context; default attributes
        // give a compatibility-profile context, which MuJoCo's fixed-function renderer needs.
        let context = unsafe {
            (egl.create_context)(
                state.display,
                state.config,
                std::ptr::null_mut(),
                [EGL_NONE].as_ptr(),
            )
        };
        if context.is_null() {
            // SAFETY: no preconditions.
            let code = unsafe { (egl.get_error)() };
            return Err(no_egl(format!(
                "eglCreateContext failed (EGL error {code:#x})"
            )));
        }
        // SAFETY: all-zero is a valid bit pattern for these plain C structs; each is then
        // initialised by its mjv_/mjr_default function before any other use.
        let mut r = unsafe {
            Renderer {
                context,
                scene: Box::new(std::mem::zeroed()),
                con: Box::new(std::mem::zeroed()),
                opt: Box::new(std::mem::zeroed()),
                pert: Box::new(std::mem::zeroed()),
                cameras: ids,
                width,
                height,
                raw: vec![0; width * height * 3],
            }
        };
        r.make_current()?;
        let m = sim.m();
        // SAFETY: the context is current on this thread; the structs are exclusively ours and
        // freed in Drop with the context current again.
        unsafe {
            c::mjv_defaultOption(&mut *r.opt);
            // robosuite's MjRenderContext hides geom group 0 (collision geoms).
            r.opt.geomgroup[0] = 0;
            c::mjv_defaultPerturb(&mut *r.pert);
            c::mjv_defaultScene(&mut *r.scene);
            c::mjr_defaultContext(&mut *r.con);
            c::mjv_makeScene(m, &mut *r.scene, MAX_GEOM);
            c::mjr_makeContext(m, &mut *r.con, c::mjtFontScale::mjFONTSCALE_150 as i32);
            c::mjr_setBuffer(c::mjtFramebuffer::mjFB_OFFSCREEN as i32, &mut *r.con);
        }
        let (ow, oh, current) = (r.con.offWidth, r.con.offHeight, r.con.currentBuffer);
        r.release();
        if current != c::mjtFramebuffer::mjFB_OFFSCREEN as i32 {
            return Err(EnvError::Render(
                "MuJoCo has no offscreen framebuffer in this GL context".into(),
            ));
        }
        if (ow as usize) < width || (oh as usize) < height {
            return Err(EnvError::Render(format!(
                "the scene's offscreen buffer is {ow}×{oh}, smaller than {width}×{height} \
                 (raise <visual><global offwidth/offheight> in the scene)"
            )));
        }
        Ok(r)
    }

    /// The EGL vendor serving the renderer (`Mesa Project` on llvmpipe).
    pub fn vendor() -> Result<String> {
        Ok(egl()?.vendor.clone())
    }

    /// Width and height of every frame.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The camera names, in the order [`Renderer::render`] indexes them.
    pub fn cameras(&self) -> impl Iterator<Item = &str> {
        self.cameras.iter().map(|(n, _)| n.as_str())
    }

    fn make_current(&self) -> Result<()> {
        let s = egl()?;
        // SAFETY: our context on the initialised display, surfaceless (EGL_KHR_surfaceless_context,
        // which Mesa and NVIDIA provide); MuJoCo renders into its own framebuffer object.
        let ok = unsafe {
            (s.egl.make_current)(
                s.display,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                self.context,
            )
        };
        if ok == 0 {
            // SAFETY: no preconditions.
            let code = unsafe { (s.egl.get_error)() };
            if code != EGL_SUCCESS {
                return Err(EnvError::Render(format!(
                    "eglMakeCurrent failed (EGL error {code:#x})"
                )));
            }
        }
        Ok(())
    }

    fn release(&self) {
        if let Ok(s) = egl() {
            // SAFETY: unbinding whatever is current on this thread has no preconditions.
            unsafe {
                (s.egl.make_current)(
                    s.display,
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                )
            };
        }
    }

    /// Render camera `index` of the current state into `self.raw`, rows bottom to top.
    fn draw(&mut self, sim: &mut Sim, index: usize) -> Result<()> {
        let (_, camid) = self.cameras[index];
        self.make_current()?;
        let viewport = mjrRect {
            left: 0,
            bottom: 0,
            width: self.width as i32,
            height: self.height as i32,
        };
        // SAFETY: all-zero is valid for the plain C camera struct; mjv_defaultCamera fills it.
        let mut cam: mjvCamera = unsafe { std::mem::zeroed() };
        // SAFETY: model and data belong together and to the model this renderer was built for
        // (LiberoEnv keeps one renderer per model); the camera id was checked at construction;
        // the context is current; `raw` holds w×h×3 bytes, the size of the viewport.
        unsafe {
            c::mjv_defaultCamera(&mut cam);
            cam.type_ = c::mjtCamera::mjCAMERA_FIXED as i32;
            cam.fixedcamid = camid;
            let m: *const c::mjModel = sim.m();
            c::mjv_updateScene(
                m,
                sim.d_mut_ptr(),
                &*self.opt,
                &*self.pert,
                &mut cam,
                c::mjtCatBit::mjCAT_ALL as i32,
                &mut *self.scene,
            );
            c::mjr_render(viewport, &mut *self.scene, &*self.con);
            c::mjr_readPixels(
                self.raw.as_mut_ptr(),
                std::ptr::null_mut(),
                viewport,
                &*self.con,
            );
        }
        self.release();
        Ok(())
    }

    /// Render camera `index` of the current state as MuJoCo reads it back: **rows bottom to
    /// top** (OpenGL's origin), which is what robosuite's camera observations are. Evaluators
    /// turn it upright with a 180° rotation (see [`Renderer::render_rotated`]).
    pub fn render_raw(&mut self, sim: &mut Sim, index: usize, out: &mut Image) -> Result<()> {
        self.draw(sim, index)?;
        out.width = self.width;
        out.height = self.height;
        out.rgb.clear();
        out.rgb.extend_from_slice(&self.raw);
        Ok(())
    }

    /// Render camera `index` as LIBERO's evaluators feed it to a policy: robosuite's image
    /// rotated by 180° (`img[::-1, ::-1]`). The result is upright but mirrored left-right
    /// relative to the camera (robosuite's image is upside down, and the rotation also reverses
    /// columns); policies trained on LIBERO demonstrations expect exactly this.
    pub fn render_rotated(&mut self, sim: &mut Sim, index: usize, out: &mut Image) -> Result<()> {
        self.draw(sim, index)?;
        out.width = self.width;
        out.height = self.height;
        out.rgb.clear();
        out.rgb.extend(self.raw.chunks_exact(3).rev().flatten());
        Ok(())
    }
}

/// `img[::-1, ::-1]`: reverse the rows and the columns.
pub fn rotate_180(src: &Image, dst: &mut Image) {
    dst.width = src.width;
    dst.height = src.height;
    dst.rgb.clear();
    dst.rgb.extend(src.rgb.chunks_exact(3).rev().flatten());
}

impl Drop for Renderer {
    fn drop(&mut self) {
        let Ok(s) = egl() else { return };
        let current = self.make_current().is_ok();
        // SAFETY: the structures were made by mjv_makeScene/mjr_makeContext; freeing the GL
        // objects needs the context current, which we just tried (without it, mjr_freeContext
        // would touch another context, so we leak instead).
        unsafe {
            c::mjv_freeScene(&mut *self.scene);
            if current {
                c::mjr_freeContext(&mut *self.con);
            }
        }
        self.release();
        // SAFETY: our context, no longer current anywhere.
        unsafe { (s.egl.destroy_context)(s.display, self.context) };
    }
}
