; hopper_ref_traj -- step the 2017 reference code from a given state and write the
; state after every step (scripts/reference/reference.py reads the file).
;
; This file is hopper's own.  It calls the reference code's routines (sa_rungekutta
; and the sa_bub*neighbors / sa_buberic2urs* list routines, which must be on GDL's
; !PATH) in the order hopperbub16 calls them, and keeps hopperbub16's bookkeeping:
;   - the contact list (pairs closer than 1.1 (R_i + R_j)) is refreshed from the
;     candidate list once the distance fallen g t since the last refresh exceeds
;     0.02; the candidate list (pairs closer than sqrt(2) (R_i + R_j)) is rebuilt
;     once it exceeds 0.2 while flowing or 0.002 while settling, and at the next
;     step after particles were removed;
;   - a "frame" falls when the distance fallen since the last one exceeds
;     overflowmax: only then are the settle test (open the exit once
;     max |v_y| / g < 0.01 over particles above y = 0), the removal of particles
;     below y = -10 and the clog test (max |v_y| / g < 1e-10) made.
;
; Input file (little-endian): int32 n, then float64 x[n], y[n], vx[n], vy[n], R[n].
; Output file: int32 n, then one record per step (the initial state is step 0):
;   float64 step, wallstate (3 settling, 2 flowing), particles left, frame (1/0),
;   then float64 [4, n] = (x, y, vx, vy) of each particle by its input index,
;   NaN once it was removed.  The run ends after nsteps, or when the code would
;   end it (drained: fewer than 2 left; clogged).
pro hopper_ref_traj, infile, outfile, gravity=gravity, dt=dt, width=width, $
    angle=angle, narrow=narrow, nooutlet=nooutlet, settling=settling, $
    nsteps=nsteps, overflowmax=overflowmax
  compile_opt idl2
  common time, count
  common thetime, time, alost

  if n_elements(angle) eq 0 then angle = 34.0d
  if n_elements(dt) eq 0 then dt = 0.1d
  if n_elements(overflowmax) eq 0 then overflowmax = 0.4d

  bub = hopper_ref_read_state(infile)
  n = n_elements(bub[0, *])
  num = n

  extra = {narrow: 0.0d}
  if keyword_set(narrow) then extra.narrow = double(narrow)
  if keyword_set(nooutlet) then extra = create_struct(extra, 'nooutlet', 1)

  hwall = sa_setuphwall(double(angle), double(width))
  grav = -double(gravity)
  dt = double(dt)
  f0 = 1.0d
  if keyword_set(settling) then wallstate = 3b else wallstate = 2b
  one = dblarr(num + 1) + 1.0d
  bubsqr = bub[4, *]^2
  bubsqrinv = bub[5, *]^2
  newvel = dblarr(2, num)
  nbtimer = dblarr(2) + 100.0d
  timeoverflow = double(overflowmax) + 0.000001d
  count = 1L
  time = 0.0d

  openw, out, outfile, /get_lun
  writeu, out, long(n)
  record = dblarr(4, n)
  record[*, *] = !values.d_nan
  record[*, bub[7, *]] = bub[0:3, *]
  writeu, out, [0.0d, double(wallstate), double(num), 0.0d], record

  for step = 1L, long(nsteps) do begin
    rebuild = (nbtimer[0] gt 0.2d and wallstate eq 2b) or (nbtimer[0] gt 0.002d and wallstate eq 3b)
    if rebuild then begin
      candidates = sa_buballneighbors(bub, distlist=distlist, r1plusr2=r1plusr2)
      nbors = sa_bubsomeneighbors(bub, candidates, distlist, r1plusr2, d2=d2, r2=r2)
      contacts = sa_buberic2urs2(bub, nbors, r2, d2, rslist=rslist, dslist=dslist)
      nbtimer[0] = 0.0d
    endif else if nbtimer[1] gt 0.02d then begin
      nbors = sa_bubsomeneighbors(bub, candidates, distlist, r1plusr2, d2=d2, r2=r2)
      contacts = sa_buberic2urs2(bub, nbors, r2, d2, rslist=rslist, dslist=dslist)
      nbtimer[1] = 0.0d
    endif else begin
      d2 = sa_bubdistance(bub, nbors)
      dslist = sa_buberic2urs3(bub, nbors, d2)
    endelse

    stopflag = 0b
    bub = sa_rungekutta(newvel, grav, bub, bubsqr, bubsqrinv, contacts, dslist, $
      rslist, one, f0, wallstate, hwall, num, stopflag=stopflag, dt, nbors, _extra=extra)

    fallen = abs(grav * dt)
    timeoverflow += fallen
    nbtimer += fallen
    frame = 0.0d
    ended = 0b
    if timeoverflow gt overflowmax then begin
      timeoverflow -= overflowmax
      frame = 1.0d
      above = where(bub[1, *] gt 0, n_above)
      if n_above gt 0 then vel = abs(float(bub[3, above] / grav)) $
      else vel = abs(float(bub[3, *] / grav))
      if wallstate eq 3b and max(vel) lt 0.01 then wallstate = 2b
      if wallstate eq 2b then begin
        gone = where(bub[1, *] lt (-10.0d), n_gone)
        ; the same swap-to-the-end removal as hopperbub16 (its order of particles
        ; decides the order of the neighbour sums)
        for j = 0L, n_gone - 1 do begin
          tmp = bub[*, num - 1] & bub[*, num - 1] = bub[*, gone[j]] & bub[*, gone[j]] = tmp
          tmp = bubsqr[num - 1] & bubsqr[num - 1] = bubsqr[gone[j]] & bubsqr[gone[j]] = tmp
          tmp = bubsqrinv[num - 1] & bubsqrinv[num - 1] = bubsqrinv[gone[j]] & bubsqrinv[gone[j]] = tmp
          num--
        endfor
        if n_gone gt 0 then begin
          if num lt 2 then ended = 1b else begin
            bub = bub[*, 0:num - 1]
            bubsqr = bubsqr[0:num - 1]
            bubsqrinv = bubsqrinv[0:num - 1]
            nbtimer[0] = 10.0d
            newvel = dblarr(2, num)
          endelse
        endif
      endif
      if max(vel) lt 1e-10 then ended = 1b
    endif
    count++

    record[*, *] = !values.d_nan
    if num ge 1 then record[*, bub[7, 0:num - 1]] = bub[0:3, 0:num - 1]
    writeu, out, [double(step), double(wallstate), double(num), frame], record
    if ended then break
  endfor
  free_lun, out
end
