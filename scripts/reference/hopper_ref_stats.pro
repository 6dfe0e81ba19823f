; hopper_ref_stats -- run the 2017 reference code (hopperbub16) once and write
; everything it returns to a binary file that hopper's wrapper reads
; (scripts/reference/reference.py).  This file is hopper's own; it calls the
; reference code, which must be on GDL's !PATH (the wrapper puts it there).
;
; File layout (little-endian): int32 nrow, int32 ncol, then float64 jamstate[4],
; float64 frames[ncol, nrow] in IDL's column-major order, i.e. nrow records of
; ncol = 8 values [x, y, vx, vy, R, 1/R, frame, id], sorted by id as
; hopperbub16 returns them.  Frames are the saved steps after the exit opened.
;
; startfile: start from this state instead of the code's own fill (hopperbub16's
; startbub; the exit is open from the first step).  Same layout as
; hopper_ref_traj.pro's input: int32 n, float64 x[n], y[n], vx[n], vy[n], R[n].
pro hopper_ref_stats, outfile, num=num, gravity=gravity, width=width, $
    narrow=narrow, seed=seed, maxframes=maxframes, overflowmax=overflowmax, $
    dt=dt, nooutlet=nooutlet, startfile=startfile
  compile_opt idl2
  s = long(seed)
  extra = {gravity: double(gravity), width: double(width), $
           overflowmax: double(overflowmax), dtuser: double(dt)}
  if keyword_set(startfile) then begin
    start = hopper_ref_read_state(startfile)
    n = n_elements(start[0, *])
    extra = create_struct(extra, 'startbub', start)
    num = n
  endif
  if keyword_set(narrow) then extra = create_struct(extra, 'narrow', double(narrow))
  if keyword_set(nooutlet) then extra = create_struct(extra, 'nooutlet', 1)
  frames = hopperbub16(long(num), long(maxframes), seed=s, jamstate=js, $
                       /noforce, _extra=extra)
  dims = size(frames, /dimensions)
  openw, lun, outfile, /get_lun
  writeu, lun, long(dims[1]), long(dims[0]), double(js), double(frames)
  free_lun, lun
end
