// The camera pose that linked views of one room share (static/viewer.js's linkViews: the study's
// three trial viewports, the web app's original and result), so they look from the same place.

// Give `view` the pose of `source` (each `{camera, controls}`: a PerspectiveCamera and its
// OrbitControls): position, orientation, zoom and orbit target. The aspect ratio stays the view's
// own, since side-by-side and stacked canvases differ in shape.
export function copyCameraPose(view, source) {
  view.camera.position.copy(source.camera.position);
  view.camera.quaternion.copy(source.camera.quaternion);
  view.camera.zoom = source.camera.zoom;
  view.camera.updateProjectionMatrix();
  view.controls.target.copy(source.controls.target);
  view.controls.update();
}
