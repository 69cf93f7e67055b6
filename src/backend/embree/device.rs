//! The Embree device: creation, release, properties, and the error callback.
//!
//! Embree reports errors through a per-device callback, possibly from its own build threads.
//! The callback writes into an [`ErrorSink`] that the [`Device`] owns (boxed, so its address
//! stays put while Embree holds it), and every wrapper call that can fail ends with
//! [`Device::check`], which turns a recorded error into `Error::Embree` with Embree's message.

use super::sys;
use crate::error::Error;
use std::ffi::{CStr, CString, c_char, c_void};
use std::sync::{Arc, Mutex};

/// The first error Embree reported since the last [`Device::check`].
#[derive(Default)]
struct ErrorSink {
    first: Mutex<Option<(sys::RTCError, String)>>,
}

impl ErrorSink {
    fn take(&self) -> Option<(sys::RTCError, String)> {
        // A poisoned lock only means a panic elsewhere while holding it; the data is a plain
        // value and still usable.
        self.first.lock().unwrap_or_else(|e| e.into_inner()).take()
    }
}

/// Called by Embree on any thread. It must not unwind into C: the body cannot panic in
/// practice (lock poisoning is handled, strings are converted lossily), and `catch_unwind`
/// guarantees it.
unsafe extern "C" fn on_error(user: *mut c_void, code: sys::RTCError, message: *const c_char) {
    let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        if user.is_null() {
            return;
        }
        // SAFETY: `user` is the `ErrorSink` registered in `Device::new`; it lives in a Box that
        // the Device frees only after `rtcReleaseDevice`, after which Embree calls no more.
        let sink = unsafe { &*(user as *const ErrorSink) };
        let text = if message.is_null() {
            String::new()
        } else {
            // SAFETY: Embree passes a NUL-terminated string valid for the call.
            unsafe { CStr::from_ptr(message) }
                .to_string_lossy()
                .into_owned()
        };
        let mut first = sink.first.lock().unwrap_or_else(|e| e.into_inner());
        if first.is_none() {
            *first = Some((code, text));
        }
    }));
}

/// Embree's name for an error code.
pub(super) fn code_name(code: sys::RTCError) -> &'static str {
    match code {
        sys::RTC_ERROR_NONE => "no error",
        sys::RTC_ERROR_INVALID_ARGUMENT => "invalid argument",
        sys::RTC_ERROR_INVALID_OPERATION => "invalid operation",
        sys::RTC_ERROR_OUT_OF_MEMORY => "out of memory",
        sys::RTC_ERROR_UNSUPPORTED_CPU => "unsupported CPU",
        sys::RTC_ERROR_CANCELLED => "cancelled",
        _ => "unknown error",
    }
}

/// The owned `RTCDevice` (released when the last [`Device`] handle drops) and its error sink.
struct DeviceInner {
    raw: sys::RTCDevice,
    sink: Box<ErrorSink>,
}

/// A shared handle to one Embree device. Scenes and geometries each hold a clone, so the device
/// and the sink its callback writes to outlive every object made from it, whatever the order
/// they are dropped in.
#[derive(Clone)]
pub(super) struct Device {
    inner: Arc<DeviceInner>,
}

impl Device {
    /// `rtcNewDevice(config)`; `None` uses Embree's defaults (all hardware threads for builds).
    pub(super) fn new(config: Option<&str>) -> Result<Device, Error> {
        let config = config.map(CString::new).transpose().map_err(|_| {
            Error::InvalidArgument("embree device config contains a NUL byte".into())
        })?;
        let ptr = config.as_ref().map_or(std::ptr::null(), |c| c.as_ptr());
        // SAFETY: `ptr` is null or a NUL-terminated string that outlives the call.
        let raw = unsafe { sys::rtcNewDevice(ptr) };
        if raw.is_null() {
            // SAFETY: a null device asks for the thread's error from device creation.
            let code = unsafe { sys::rtcGetDeviceError(std::ptr::null_mut()) };
            // Embree 3 has no message for a device that does not exist; the code and the
            // config we passed are what there is.
            let cfg = config.as_ref().map_or("".into(), |c| c.to_string_lossy());
            return Err(Error::Embree(format!(
                "rtcNewDevice(\"{cfg}\"): cannot create a device: {}",
                code_name(code)
            )));
        }
        let inner = DeviceInner {
            raw,
            sink: Box::default(),
        };
        let user = &*inner.sink as *const ErrorSink as *mut c_void;
        // SAFETY: `raw` is live; `on_error` matches `RTCErrorFunction`, and `user` points to the
        // boxed sink, which outlives the device (see `Drop`).
        unsafe { sys::rtcSetDeviceErrorFunction(raw, Some(on_error), user) };
        // `Arc` although `DeviceInner` (a raw handle) is neither Send nor Sync, on purpose:
        // every scene and geometry holds a clone, and `CommittedScene` and `Top` are made
        // Send + Sync by hand (see their SAFETY comments), so the last clone may be dropped on
        // any thread and the count must be atomic.
        #[allow(clippy::arc_with_non_send_sync)]
        let device = Device {
            inner: Arc::new(inner),
        };
        // The config string may have been rejected after the device was created.
        device.check("rtcNewDevice")?;
        Ok(device)
    }

    pub(super) fn raw(&self) -> sys::RTCDevice {
        self.inner.raw
    }

    /// Whether two handles refer to the same device.
    pub(super) fn same(&self, other: &Device) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
    }

    /// Forget errors recorded so far, before a call whose errors [`Device::check`] reports.
    pub(super) fn clear(&self) {
        self.inner.sink.take();
        // SAFETY: `raw` is live; this reads and resets the calling thread's error code.
        unsafe { sys::rtcGetDeviceError(self.raw()) };
    }

    /// `Err` with Embree's message if `what` (the call just made) reported an error.
    pub(super) fn check(&self, what: &str) -> Result<(), Error> {
        // SAFETY: `raw` is live; this reads and resets the calling thread's error code.
        let code = unsafe { sys::rtcGetDeviceError(self.raw()) };
        match self.inner.sink.take() {
            Some((c, msg)) if msg.is_empty() => {
                Err(Error::Embree(format!("{what}: {}", code_name(c))))
            }
            Some((c, msg)) => Err(Error::Embree(format!("{what}: {} ({msg})", code_name(c)))),
            None if code != sys::RTC_ERROR_NONE => {
                Err(Error::Embree(format!("{what}: {}", code_name(code))))
            }
            None => Ok(()),
        }
    }

    /// `rtcGetDeviceProperty`; an unknown property is an Embree error.
    pub(super) fn property(&self, prop: sys::RTCDeviceProperty) -> Result<isize, Error> {
        self.clear();
        // SAFETY: `raw` is live; the call only reads the device.
        let v = unsafe { sys::rtcGetDeviceProperty(self.raw(), prop) };
        self.check("rtcGetDeviceProperty")?;
        Ok(v)
    }

    /// `major.minor.patch`, e.g. `3.13.5`, from `RTC_DEVICE_PROPERTY_VERSION`
    /// (`10000·major + 100·minor + patch`).
    pub(super) fn version(&self) -> Result<String, Error> {
        let v = self.property(sys::RTC_DEVICE_PROPERTY_VERSION)?;
        Ok(format!("{}.{}.{}", v / 10000, v / 100 % 100, v % 100))
    }
}

impl Drop for DeviceInner {
    fn drop(&mut self) {
        // SAFETY: we own the one reference to `raw` that we took. This runs when the last
        // handle goes, and every scene or geometry holds a handle until after its own release,
        // so nothing made from the device is alive and no callback can reach `sink` after
        // this; the Box is freed only after the call.
        unsafe { sys::rtcReleaseDevice(self.raw) };
    }
}
