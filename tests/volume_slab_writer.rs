//! Slab-by-slab volume writing: the bytes of the whole-volume writer, read back by weavemap and
//! by tifffile (BigTIFF included), and no partial output on failure.

use std::path::Path;
use std::process::Command;

use ndarray::{s, Array3};
use weavemap::volume::io::{
    read_volume, write_volume, write_volume_by_slabs, write_volume_with, ReadOptions, SlabWriteOptions, SlabWriter,
    WriteOptions,
};
use weavemap::volume::{AnyVolume, Volume, VolumeMeta, Voxel};

/// A volume whose every voxel differs from its neighbours: `v(i, j, k) = f(i + 7 j + 31 k)`.
fn volume<T: Voxel>(shape: [usize; 3], f: impl Fn(usize) -> f32) -> Volume<T> {
    let [nx, ny, nz] = shape;
    let data = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| T::from_f32(f(i + 7 * j + 31 * k)));
    let meta = VolumeMeta { voxel_size: Some([0.0125, 0.0125, 0.0125]), unit: Some("mm".into()), ..Default::default() };
    Volume { data, meta }
}

/// Writes `vol` with a [`SlabWriter`] in slabs of `depth` slices.
fn write_by_slabs<T: Voxel>(path: &Path, vol: &Volume<T>, depth: usize, opts: &SlabWriteOptions) {
    let mut w = SlabWriter::<T>::create(path, vol.shape_xyz(), &vol.meta, opts).unwrap();
    let nz = vol.data.dim().0;
    for z in (0..nz).step_by(depth) {
        w.write_slab(vol.data.slice(s![z..(z + depth).min(nz), .., ..])).unwrap();
    }
    w.finish().unwrap();
}

fn same_bytes_for<T: Voxel>(f: impl Fn(usize) -> f32) {
    let dir = tempfile::tempdir().unwrap();
    let vol = volume::<T>([13, 9, 11], f);
    for ext in ["tif", "raw", "mhd", "mha", "nhdr", "nrrd"] {
        let whole = dir.path().join(format!("whole.{ext}"));
        let slabs = dir.path().join(format!("slabs.{ext}"));
        write_volume(&whole, &vol).unwrap();
        // Uneven slabs: 4 + 4 + 3 slices.
        write_by_slabs(&slabs, &vol, 4, &SlabWriteOptions::default());
        let (a, b) = (std::fs::read(&whole).unwrap(), std::fs::read(&slabs).unwrap());
        let text = |b: Vec<u8>| String::from_utf8_lossy(&b).replace("slabs.", "whole.").into_bytes();
        if ext == "mhd" || ext == "nhdr" {
            // The header names its data file.
            assert_eq!(text(a), text(b), "{ext} header, {:?}", T::DTYPE);
            let (a, b) =
                (std::fs::read(whole.with_extension("raw")).unwrap(), std::fs::read(slabs.with_extension("raw")));
            assert_eq!(a, b.unwrap(), "{ext} data, {:?}", T::DTYPE);
        } else {
            assert_eq!(a.len(), b.len(), "{ext} length, {:?}", T::DTYPE);
            assert!(a == b, "{ext} bytes differ, {:?}", T::DTYPE);
        }
    }
    // BigTIFF forced on both writers.
    let whole = dir.path().join("whole_big.tif");
    let slabs = dir.path().join("slabs_big.tif");
    write_volume_with(&whole, &vol, &WriteOptions { bigtiff: true, ..Default::default() }).unwrap();
    write_by_slabs(&slabs, &vol, 5, &SlabWriteOptions { bigtiff: true });
    assert!(std::fs::read(&whole).unwrap() == std::fs::read(&slabs).unwrap(), "BigTIFF bytes differ");
    assert_eq!(&std::fs::read(&slabs).unwrap()[..4], b"II+\0");
}

#[test]
fn slab_written_files_equal_the_whole_volume_writer() {
    same_bytes_for::<u8>(|n| (n % 251) as f32);
    same_bytes_for::<u16>(|n| (n * 97 % 65_521) as f32);
    same_bytes_for::<f32>(|n| n as f32 * 0.37 - 50.0);
}

fn as_f32(v: AnyVolume) -> Volume<f32> {
    v.into_f32()
}

#[test]
fn slab_written_tiff_is_read_by_weavemap_and_tifffile() {
    let dir = tempfile::tempdir().unwrap();
    let vol = volume::<u16>([21, 10, 6], |n| (n * 13 % 60_000) as f32);
    for big in [false, true] {
        let path = dir.path().join(if big { "big.tif" } else { "classic.tif" });
        // Through the parallel helper, in slabs of 4 slices.
        let data = &vol.data;
        write_volume_by_slabs(&path, vol.shape_xyz(), &vol.meta, &SlabWriteOptions { bigtiff: big }, 4, |z| {
            Ok(data.slice(s![z, .., ..]).to_owned())
        })
        .unwrap();
        let back = read_volume(&path, &ReadOptions::default()).unwrap();
        assert_eq!(back.meta().voxel_size, Some([0.0125, 0.0125, 0.0125]));
        assert_eq!(as_f32(back).data, vol.to_f32().data);
        // tifffile (Python) reads the pages; the checksum is over all voxels in file order.
        let script = "import sys, tifffile, numpy as np\n\
            with tifffile.TiffFile(sys.argv[1]) as t:\n\
            \x20   a = t.asarray()\n\
            \x20   print(t.is_bigtiff, a.shape, a.dtype, int(a.astype(np.uint64).sum()), int(a[5, 9, 20]))\n";
        let out = Command::new("python3").arg("-c").arg(script).arg(&path).output().expect("python3 runs");
        assert!(out.status.success(), "tifffile: {}", String::from_utf8_lossy(&out.stderr));
        let line = String::from_utf8_lossy(&out.stdout).trim().to_string();
        let sum: u64 = vol.data.iter().map(|&v| v as u64).sum();
        let want = format!("{} (6, 10, 21) uint16 {sum} {}", if big { "True" } else { "False" }, vol.data[[5, 9, 20]]);
        assert_eq!(line, want);
    }
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

#[test]
fn unfinished_or_wrong_slabs_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let vol = volume::<u8>([8, 6, 5], |n| (n % 200) as f32);
    for ext in ["tif", "raw", "mhd"] {
        let path = dir.path().join(format!("out.{ext}"));
        // Dropped after two of five slices.
        {
            let mut w =
                SlabWriter::<u8>::create(&path, vol.shape_xyz(), &vol.meta, &SlabWriteOptions::default()).unwrap();
            w.write_slab(vol.data.slice(s![0..2, .., ..])).unwrap();
            assert_eq!(names(dir.path()).len(), 1, "the temporary file exists while writing");
        }
        assert!(names(dir.path()).is_empty(), "{ext}: left behind {:?}", names(dir.path()));
        // Finished early: an error, no file.
        let mut w = SlabWriter::<u8>::create(&path, vol.shape_xyz(), &vol.meta, &SlabWriteOptions::default()).unwrap();
        w.write_slab(vol.data.slice(s![0..4, .., ..])).unwrap();
        let e = w.finish().unwrap_err().to_string();
        assert!(e.contains("4 of 5 slices"), "{e}");
        assert!(names(dir.path()).is_empty(), "{ext}: left behind {:?}", names(dir.path()));
        // A slab of the wrong slice size, too many slices.
        let mut w = SlabWriter::<u8>::create(&path, vol.shape_xyz(), &vol.meta, &SlabWriteOptions::default()).unwrap();
        let e = w.write_slab(vol.data.slice(s![0..2, .., 1..])).unwrap_err().to_string();
        assert!(e.contains("7 x 6 slices for a volume of 8 x 6"), "{e}");
        w.write_slab(vol.data.slice(s![0..4, .., ..])).unwrap();
        let e = w.write_slab(vol.data.slice(s![0..2, .., ..])).unwrap_err().to_string();
        assert!(e.contains("more slices than the volume holds"), "{e}");
        drop(w);
        assert!(names(dir.path()).is_empty(), "{ext}: left behind {:?}", names(dir.path()));
    }
    // A producer error in the parallel helper: no file.
    let path = dir.path().join("fails.tif");
    let r = write_volume_by_slabs::<u8, _>(&path, [8, 6, 40], &VolumeMeta::default(), &Default::default(), 3, |z| {
        if z.start >= 20 {
            Err(weavemap::Error::InvalidInput("slab failed".into()))
        } else {
            Ok(Array3::zeros((z.len(), 6, 8)))
        }
    });
    assert!(r.unwrap_err().to_string().contains("slab failed"));
    assert!(names(dir.path()).is_empty(), "left behind {:?}", names(dir.path()));
}
